//! `tune --law pfvsta --simulate`: PFVSTA self-tuned on the seed-002 scan (issue 15) in the
//! in-process simulation, from the printed gains of Fig. 6: the loop of
//! `control::sta::tuning` with a progress bar, and the JSON of the ISMC `tune --json`
//! (`iterations[].cost`, `best.cost`). Only simulated: the daemon has no PFVSTA trial gains
//! yet.

use control::any_law::LawSpec;
use control::ismc::self_tuning::{StepKind, Verdict};
use control::models::seed002;
use control::sta::tuning::{Iteration, ScanTuning, Tuned, TunerConfig, tuned_params, tuning_scan};
use indicatif::{ProgressBar, ProgressStyle};

/// What `tune --law pfvsta` was asked.
pub struct Options {
    /// Experiments to run.
    pub iterations: usize,
    /// β of the update.
    pub beta: f64,
    /// Sample rate of the loop, Hz.
    pub rate_hz: f64,
    /// Print one JSON object.
    pub json: bool,
}

/// Runs the tuning and prints it.
pub fn tune(o: &Options) -> Result<(), String> {
    if !(o.rate_hz.is_finite() && o.rate_hz > 0.0) {
        return Err(format!(
            "--rate must be a positive rate in Hz, got {}",
            o.rate_hz
        ));
    }
    if !(o.beta > 0.0 && o.beta <= 1.0) {
        return Err(format!("--beta must be in (0, 1], got {}", o.beta));
    }
    let model = seed002();
    let LawSpec::Pfvsta(start) = model.fig6_printed["PFVSTA"] else {
        return Err("the seed-002 model file's PFVSTA gains are not PFVSTA's".into());
    };
    let cfg = TunerConfig {
        beta: o.beta,
        ..TunerConfig::default()
    };
    let scan = tuning_scan(1.0 / o.rate_hz);
    let tuned = tuned_params(&start);
    let pb = ProgressBar::new(o.iterations as u64);
    pb.set_style(
        ProgressStyle::with_template("tuning [{bar:40}] {pos}/{len} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let result = ScanTuning::new(&model, scan)
        .and_then(|t| {
            t.tune(start, &tuned, &cfg, o.iterations, |r| {
                pb.set_message(format!("J {:.4e}", r.cost));
                pb.inc(1);
            })
        })
        .map_err(|e| format!("PFVSTA tuning at {} Hz: {e}", o.rate_hz))?;
    pb.finish_and_clear();
    if o.json {
        println!(
            "{}",
            serde_json::json!({
                "law": "pfvsta",
                "experiments": "simulated",
                "rate_hz": o.rate_hz,
                "scan": scan,
                "config": cfg,
                "tuned": tuned,
                "iterations": result.iterations,
                "best": {"gains": result.best, "cost": result.best_cost},
            })
        );
    } else {
        println!(
            "PFVSTA self-tuning, simulated seed-002 scan at {} Hz, β = {}:",
            o.rate_hz, o.beta
        );
        print_table(&result.iterations, &tuned);
        println!(
            "best: {}, J = {:.5e} m²",
            serde_json::to_string(&result.best).map_err(|e| e.to_string())?,
            result.best_cost
        );
    }
    Ok(())
}

/// One row per experiment: J, the verdict, the step and the tuned parameters tried.
fn print_table(rows: &[Iteration], tuned: &[Tuned]) {
    let names: String = tuned
        .iter()
        .map(|t| format!(" {:>12}", t.param.name()))
        .collect();
    println!(
        "{:>3} {:>12} {:>8} {:>4}{names}",
        "k", "J [m²]", "verdict", "step"
    );
    for r in rows {
        let values: String = tuned
            .iter()
            .map(|t| format!(" {:>12.4}", t.param.get(&r.tried)))
            .collect();
        let step = match r.kind {
            StepKind::GaussNewton => "GN",
            StepKind::LevenbergMarquardt => "LM",
        };
        let verdict = match r.verdict {
            Verdict::Accepted => "accept",
            Verdict::Rejected => "reject",
        };
        println!(
            "{:>3} {:>12.5e} {verdict:>8} {step:>4}{values}",
            r.k, r.cost
        );
    }
}
