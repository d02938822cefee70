//! Issue 15: PFVSTA self-tuned on the seed-002 scan (Fig. 6), against its printed gains and
//! against LVGSTA and FCGSTA with theirs.
//!
//! The tuner ([`control::sta::tuning`]) runs the scan of `tuning_scan` (its own noise seed) and
//! minimises J = Σ e² over the moving phases, A/D and scan (e measured); the table is then taken on
//! the scan of `pfvsta_scan` (noise seed CHECK_SEED, a different noise sample) at several
//! noise levels, with the true error e = p − r per phase, so no gain is tuned to one phase
//! or one noise sample. First the normalised sensitivities |θ ∂J/∂θ|/J at the printed gains
//! that pick the tuned parameters.
//!
//! `cargo run --release -p control --example pfvsta_tune -- [--rate 10000|5000] [--json]
//!  [--noise-m SIGMA] [--iterations N]`

// Each example reads only the flags it takes.
#[allow(dead_code)]
#[path = "common/args.rs"]
mod args;

use control::any_law::LawSpec;
use control::models::seed002;
use control::scan::ScanPhase;
use control::seed002_scan::{ScanExperiment, ScanRun};
use control::sta::tuning::{
    CostSensitivity, ScanTuning, TunerConfig, Tuning, tuned_params, tuning_scan,
};
use serde_json::json;

/// The noise sample of the check (that of `pfvsta_scan`; the tuner's is another).
const CHECK_SEED: u64 = 2;
/// Noise levels of the check, m.
const CHECK_NOISE_M: [f64; 3] = [1e-9, 1e-8, 3e-8];
/// Relative step of the central differences of J in the sensitivity table. J is rough at
/// this scale where the loop chatters (h2 at 5 kHz): the column shows it.
const FD_STEP: f64 = 1e-3;
const BASELINES: [&str; 2] = ["LVGSTA", "FCGSTA"];
const PHASES: [ScanPhase; 3] = [ScanPhase::Idle, ScanPhase::AccelDecel, ScanPhase::Scan];

fn main() {
    if let Err(e) = run() {
        eprintln!("pfvsta_tune: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args = args::parse(&["--rate", "--noise-m", "--json", "--iterations"])?;
    let model = seed002();
    let LawSpec::Pfvsta(printed) = model.fig6_printed["PFVSTA"] else {
        return Err("the model file's PFVSTA gains are not PFVSTA's".into());
    };
    let cfg = TunerConfig::default();
    let tuning = ScanTuning::new(
        &model,
        ScanExperiment {
            noise_std_m: args.noise_std_m,
            ..tuning_scan(1.0 / args.rate_hz)
        },
    )?;
    let sens = tuning.cost_sensitivities(&printed, cfg.smoothing, FD_STEP)?;
    let tuned = tuning.tune(
        printed,
        &tuned_params(&printed),
        &cfg,
        args.iterations,
        |_| {},
    )?;

    let mut checks = Vec::new();
    for noise in CHECK_NOISE_M {
        let exp = ScanExperiment {
            noise_std_m: noise,
            noise_seed: CHECK_SEED,
            ..*tuning.scan()
        };
        let mut rows = vec![
            (
                "PFVSTA printed",
                exp.run(
                    &model,
                    &mut LawSpec::Pfvsta(printed).build(exp.period_s, None)?,
                )?,
            ),
            (
                "PFVSTA tuned",
                exp.run(
                    &model,
                    &mut LawSpec::Pfvsta(tuned.best).build(exp.period_s, None)?,
                )?,
            ),
        ];
        for name in BASELINES {
            let spec = model
                .fig6_printed
                .get(name)
                .ok_or(format!("no gains for {name}"))?;
            rows.push((name, exp.run(&model, &mut spec.build(exp.period_s, None)?)?));
        }
        checks.push((noise, rows));
    }
    if args.json {
        let checks: Vec<_> = checks
            .iter()
            .map(|(noise, rows)| {
                let laws: serde_json::Map<_, _> = rows
                    .iter()
                    .map(|(n, r)| (n.to_string(), summary(r)))
                    .collect();
                json!({"noise_std_m": noise, "noise_seed": CHECK_SEED, "laws": laws})
            })
            .collect();
        let out = json!({
            "rate_hz": args.rate_hz, "tune_noise_std_m": args.noise_std_m, "tune_noise_seed": tuning.scan().noise_seed,
            "cost": "J = sum of e_measured^2 over the moving phases (A/D and scan), m^2",
            "sensitivities": sens, "config": cfg, "tuned_params": tuned_params(&printed),
            "printed": printed, "iterations": tuned.iterations,
            "best": {"gains": tuned.best, "cost": tuned.best_cost}, "checks": checks,
        });
        println!("{out}");
    } else {
        print_report(&args, &sens, &tuned, &checks);
    }
    Ok(())
}

fn summary(run: &ScanRun) -> serde_json::Value {
    let stats = |p| {
        let s = run.phase_stats(p);
        json!({"rms_m": s.rms_m, "max_m": s.max_m})
    };
    json!({
        "idle": stats(ScanPhase::Idle), "ad": stats(ScanPhase::AccelDecel),
        "scan": stats(ScanPhase::Scan), "bounded": run.is_bounded(),
        "u_rms": run.u_rms(), "du_rms": run.du_rms(),
    })
}

fn print_report(
    args: &args::Args,
    sens: &[CostSensitivity],
    tuned: &Tuning,
    checks: &[(f64, Vec<(&str, ScanRun)>)],
) {
    println!(
        "PFVSTA self-tuning on the seed-002 scan at {} Hz: tuned with noise σ = {:.0e} m (seed {}), \
         J = Σ e_measured² over the moving phases (A/D and scan)",
        args.rate_hz,
        args.noise_std_m,
        tuning_scan(1.0).noise_seed
    );
    println!("\nSensitivity of J at the printed gains, |θ ∂J/∂θ| / J:");
    println!(
        "{:<14} {:>12} {:>12} {:>12}",
        "parameter", "θ", "tangent", "FD ±0.1 %"
    );
    for s in sens {
        let tangent = s
            .from_tangent
            .map_or("—".to_string(), |t| format!("{:.3e}", (t / s.cost).abs()));
        println!(
            "{:<14} {:>12.4} {:>12} {:>12.3e}",
            s.param.name(),
            s.value,
            tangent,
            (s.finite_difference / s.cost).abs()
        );
    }
    println!("\nIterations:");
    println!(
        "{:>3} {:>12} {:>9} {:>6}  gains tried",
        "k", "J m²", "verdict", "β"
    );
    for it in &tuned.iterations {
        println!(
            "{:>3} {:>12.4e} {:>9} {:>6.3}  {}",
            it.k,
            it.cost,
            format!("{:?}", it.verdict),
            it.beta,
            gains(&it.tried)
        );
    }
    if let Some(first) = tuned.iterations.first() {
        println!(
            "\nprinted: {}  J = {:.4e} m²",
            gains(&first.tried),
            first.cost
        );
    }
    println!(
        "tuned:   {}  J = {:.4e} m²",
        gains(&tuned.best),
        tuned.best_cost
    );
    for (noise, rows) in checks {
        println!(
            "\nCheck: noise σ = {noise:.0e} m (seed {CHECK_SEED}), step on; true e = p − r, RMS in µm"
        );
        println!(
            "{:<16} {:>9} {:>9} {:>9} {:>9} {:>9}",
            "law", "idle", "A/D", "scan", "u rms V", "Δu rms V"
        );
        for (name, run) in rows {
            let cols: String = PHASES
                .iter()
                .map(|&p| format!(" {:>9.4}", run.phase_stats(p).rms_m * 1e6))
                .collect();
            println!(
                "{name:<16}{cols} {:>9.4} {:>9.4}",
                run.u_rms(),
                run.du_rms()
            );
        }
        let scan = |i: usize| rows[i].1.phase_stats(ScanPhase::Scan).rms_m;
        println!(
            "tuned vs printed scan RMS: {:+.1} %",
            (scan(1) / scan(0) - 1.0) * 100.0
        );
    }
}

fn gains(s: &control::any_law::PfvstaSpec) -> String {
    format!(
        "k1 {:.4} k2 {:.4} a {:.4} xi {:.3} h1 {:.4}|r̈|+{:.4} h2 {:.4}|r̈|+{:.4}",
        s.k1, s.k2, s.a, s.xi, s.h1.per_accel, s.h1.base, s.h2.per_accel, s.h2.base
    )
}
