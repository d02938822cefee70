//! Seed 002, Fig. 6: the six controllers on the forth-and-back scan with measurement
//! noise and the step input disturbance. Per controller and phase the RMS and MAX of e, the
//! valid scanning error e_s and t_p/t_s (Fig. 12, made well-posed: see
//! `control::scan::ValidScan`), the RMS of u; writes out/pfvsta_scan_<rate>.png.
//!
//! Every law runs with the printed gains. A law whose printed gains fail on this plant at
//! this rate — unbounded, or chattering at the sample rate (in a noise-free run the command
//! changes more from sample to sample than its own RMS) — is run again, in a separate and
//! labelled table, with the nearest gains that work under one rule for all: every gain of
//! the law (h1 and h2; Kp, Ki, Kd and the ΔKp) halved until it works.
//!
//! `cargo run --release -p control --example pfvsta_scan -- [--rate 10000|5000] [--json]
//!  [--noise-m SIGMA] [--no-step]`

// Each example reads only the flags it takes.
#[allow(dead_code)]
#[path = "common/args.rs"]
mod args;

use control::any_law::{CgstaSpec, FcgstaSpec, IsmcSpec, LawSpec, LvgstaSpec, PfvstaSpec};
use control::models::seed002;
use control::scan::ScanPhase;
use control::seed002_scan::{ScanExperiment, ScanRun};
use control::sta::{AccelGain, VgpidParams};
use plotters::prelude::*;
use serde_json::json;

/// Plots go to `out/` in the workspace root, wherever the example is started from.
const OUT_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../out");
const ORDER: [&str; 6] = ["CGSTA", "LVGSTA", "FCGSTA", "PFVSTA", "IFVSTA", "VGPID"];
/// e_s is taken over the last 90% of each scan.
const VALID_FRACTION: f64 = 0.9;
/// "step max" is the MAX of e over this window after the step disturbance, s.
const STEP_WINDOW_S: f64 = 0.1;
/// t_p/t_s is the time after the last exit from ±BAND_M.
const BAND_M: f64 = 1e-6;

fn main() {
    if let Err(e) = run() {
        eprintln!("pfvsta_scan: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args = args::parse(&["--rate", "--noise-m", "--json", "--no-step"])?;
    let model = seed002();
    let exp = ScanExperiment {
        period_s: 1.0 / args.rate_hz,
        noise_std_m: args.noise_std_m,
        noise_seed: 2,
        step_disturbance: args.step,
    };
    let quiet = ScanExperiment {
        noise_std_m: 0.0,
        ..exp
    };
    let works = |spec: &LawSpec| -> Result<bool, Box<dyn std::error::Error>> {
        let run = quiet.run(&model, &mut spec.build(exp.period_s, None)?)?;
        Ok(run.is_bounded() && run.du_rms() < run.u_rms())
    };
    let (mut runs, mut nearest) = (Vec::new(), Vec::new());
    for name in ORDER {
        let spec = model
            .fig6_printed
            .get(name)
            .ok_or(format!("no gains for {name}"))?;
        runs.push((name, exp.run(&model, &mut spec.build(exp.period_s, None)?)?));
        if works(spec)? {
            continue;
        }
        for halvings in 1..=20 {
            let spec = scaled(spec, 0.5_f64.powi(halvings));
            if works(&spec)? {
                let run = exp.run(&model, &mut spec.build(exp.period_s, None)?)?;
                nearest.push((name, halvings, spec, run));
                break;
            }
        }
    }
    if args.json {
        let controllers: serde_json::Map<_, _> = runs
            .iter()
            .map(|(name, run)| (name.to_string(), summary(run)))
            .collect();
        let nearest: serde_json::Map<_, _> = nearest
            .iter()
            .map(|(name, k, spec, run)| {
                (
                    name.to_string(),
                    json!({"halvings": k, "gains": spec, "result": summary(run)}),
                )
            })
            .collect();
        let out = json!({
            "rate_hz": args.rate_hz, "noise_std_m": args.noise_std_m, "step_disturbance": args.step,
            "valid_fraction": VALID_FRACTION, "band_m": BAND_M, "controllers": controllers,
            "nearest_working_gains": nearest,
        });
        println!("{out}");
    } else {
        print_table(&args, &runs);
        if !nearest.is_empty() {
            let names: Vec<&str> = nearest.iter().map(|r| r.0).collect();
            println!(
                "\nPrinted gains fail for {}. NEAREST WORKING GAINS (every gain halved k times):",
                names.join(", ")
            );
            print_header();
            for (name, k, spec, run) in &nearest {
                print_row(&format!("{name}/2^{k}"), run);
                println!("           {}", serde_json::to_string(spec)?);
            }
        }
    }
    let path = format!("{OUT_DIR}/pfvsta_scan_{}.png", args.rate_hz as u64);
    plot(&runs, &path)?;
    if !args.json {
        println!("wrote {path}");
    }
    Ok(())
}

fn summary(run: &ScanRun) -> serde_json::Value {
    let stats = |p| {
        let s = run.phase_stats(p);
        json!({"rms_m": s.rms_m, "max_m": s.max_m})
    };
    let scans = run.valid_scans(VALID_FRACTION, BAND_M);
    json!({
        "idle": stats(ScanPhase::Idle), "ad": stats(ScanPhase::AccelDecel), "scan": stats(ScanPhase::Scan),
        "step_max_m": run.after_step_stats(STEP_WINDOW_S).max_m,
        "e_s_m": scans[0].e_s_m.max(scans[1].e_s_m),
        "tp_over_ts": scans[0].tp_over_ts.min(scans[1].tp_over_ts),
        "u_rms": run.u_rms(), "du_rms": run.du_rms(), "bounded": run.is_bounded(),
    })
}

fn print_table(args: &args::Args, runs: &[(&str, ScanRun)]) {
    println!(
        "Seed 002, Fig. 6: scan at {} Hz, noise σ = {:.1e} m, step {} V at the input{}",
        args.rate_hz,
        args.noise_std_m,
        seed002().step_disturbance.input_v,
        if args.step { "" } else { " (off)" }
    );
    println!(
        "e = p − r in µm; e_s over the last {:.0}% of each scan, t_p/t_s after the last exit from ±{} µm\n",
        VALID_FRACTION * 100.0,
        BAND_M * 1e6
    );
    print_header();
    for (name, run) in runs {
        print_row(name, run);
    }
}

fn print_header() {
    let cols = [
        "idle rms", "idle max", "A/D rms", "A/D max", "scan rms", "scan max", "step max", "e_s",
    ];
    let cols: String = cols.iter().map(|c| format!(" {c:>9}")).collect();
    println!(
        "{:<10}{cols} {:>7} {:>8} {:>9}",
        "law", "tp/ts", "u rms V", "Δu rms V"
    );
}

fn print_row(name: &str, run: &ScanRun) {
    if !run.is_bounded() {
        println!("{name:<10} UNBOUNDED: |e| reaches 1 m, the loop is unstable at this rate");
        return;
    }
    let phases = [ScanPhase::Idle, ScanPhase::AccelDecel, ScanPhase::Scan];
    let v = run.valid_scans(VALID_FRACTION, BAND_M);
    let mut um: Vec<f64> = phases
        .iter()
        .map(|&p| run.phase_stats(p))
        .flat_map(|s| [s.rms_m, s.max_m])
        .collect();
    um.push(run.after_step_stats(STEP_WINDOW_S).max_m);
    um.push(v[0].e_s_m.max(v[1].e_s_m));
    let cols: String = um.iter().map(|x| format!(" {:>9.4}", x * 1e6)).collect();
    println!(
        "{name:<10}{cols} {:>7.3} {:>8.4} {:>9.4}",
        v[0].tp_over_ts.min(v[1].tp_over_ts),
        run.u_rms(),
        run.du_rms(),
    );
}

/// `spec` with every gain multiplied by `c` (the surface is kept).
fn scaled(spec: &LawSpec, c: f64) -> LawSpec {
    let g = |h: AccelGain| AccelGain {
        per_accel: h.per_accel * c,
        base: h.base * c,
    };
    match *spec {
        LawSpec::Ismc(s) => LawSpec::Ismc(IsmcSpec {
            kappa: s.kappa * c,
            ..s
        }),
        LawSpec::Cgsta(s) => LawSpec::Cgsta(CgstaSpec {
            h1: s.h1 * c,
            h2: s.h2 * c,
            ..s
        }),
        LawSpec::Lvgsta(s) => LawSpec::Lvgsta(LvgstaSpec {
            h1: g(s.h1),
            h2: g(s.h2),
            ..s
        }),
        LawSpec::Fcgsta(s) => LawSpec::Fcgsta(FcgstaSpec {
            h1: s.h1 * c,
            h2: s.h2 * c,
            ..s
        }),
        LawSpec::Pfvsta(s) => LawSpec::Pfvsta(PfvstaSpec {
            h1: g(s.h1),
            h2: g(s.h2),
            ..s
        }),
        LawSpec::Ifvsta(s) => LawSpec::Ifvsta(PfvstaSpec {
            h1: g(s.h1),
            h2: g(s.h2),
            ..s
        }),
        LawSpec::Vgpid(p) => LawSpec::Vgpid(VgpidParams {
            kp: p.kp * c,
            ki: p.ki * c,
            kd: p.kd * c,
            dkp_ad: p.dkp_ad * c,
            dkp_other: p.dkp_other * c,
        }),
    }
}

fn plot(runs: &[(&str, ScanRun)], path: &str) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(OUT_DIR)?;
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((runs.len(), 1));
    let colours = [RED, BLUE, MAGENTA, GREEN, CYAN, BLACK];
    for (((name, run), panel), colour) in runs.iter().zip(&panels).zip(colours) {
        let t = &run.trace.t_s;
        let e: Vec<f64> = run.error_m().map(|e| e * 1e6).collect();
        let lim = e
            .iter()
            .map(|e| e.abs())
            .filter(|e| e.is_finite())
            .fold(1e-3, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .margin(4)
            .x_label_area_size(18)
            .y_label_area_size(60)
            .build_cartesian_2d(t[0]..t[t.len() - 1], -lim * 1.05..lim * 1.05)?;
        chart
            .configure_mesh()
            .y_desc("e [µm]")
            .x_labels(8)
            .y_labels(4)
            .draw()?;
        let pts = t.iter().zip(&e).map(|(&t, &e)| (t, e.clamp(-lim, lim)));
        chart
            .draw_series(LineSeries::new(pts, colour.stroke_width(1)))?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        if let Some(at) = run.step_at_s {
            chart.draw_series(DashedLineSeries::new(
                [(at, -lim), (at, lim)],
                4,
                4,
                BLACK.stroke_width(1),
            ))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
