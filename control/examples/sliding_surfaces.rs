//! Seed 002, Fig. 4: the error dynamics on four sliding surfaces with s held at 1 (the
//! uncertainty the switching law leaves), ξ = a = 0.5, integrated at 10 kHz:
//! - LSS s = ė + k2 e;  ISS s = ė + k1 ∫e + k2 e;  FSS s = ė + k1 D^{ξ−1}[e] + k2 e;
//! - proposed s = ė + k1 D^{ξ−1}[sig(e)^a] + k2 sig(e)^{1/a} (eq. 8).
//!
//! Run with the printed k1 = 8, k2 = 500 and with the two swapped (k1 = 500, k2 = 8): the
//! behaviour the paper describes appears only with the swap. Prints e at the times the
//! paper discusses, writes out/sliding_surfaces.png.
//!
//! `cargo run --release -p control --example sliding_surfaces [-- --json]`

use control::models::seed002;
use control::sta::{Surface, SurfaceParams};
use plotters::prelude::*;
use serde_json::json;

/// Plots go to `out/` in the workspace root, wherever the example is started from.
const OUT_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../out");
const PERIOD_S: f64 = 1e-4;
const TIMES_S: [f64; 9] = [0.01, 0.05, 0.1, 0.2, 0.5, 1.0, 1.4, 1.45, 1.5];
const NAMES: [&str; 4] = ["LSS", "ISS", "FSS", "proposed"];

/// ė = s − g(e) for the surface, explicit Euler: e(k+1) = e(k) + ΔT (s − g(e(k))).
fn trajectory(name: &str, k1: f64, k2: f64, xi: f64, a: f64, s: f64, n: usize) -> Vec<f64> {
    let params = match name {
        "LSS" | "ISS" => SurfaceParams::linear(k2),
        "FSS" => SurfaceParams { k1, k2, xi, a: 1.0 },
        _ => SurfaceParams { k1, k2, xi, a },
    };
    let mut surface = Surface::new(params, PERIOD_S).expect("valid surface");
    let (mut e, mut integral) = (0.0, 0.0);
    let mut out = Vec::with_capacity(n + 1);
    for _ in 0..=n {
        out.push(e);
        // With ė = 0 the surface returns its e-terms alone: g(e).
        let mut g = surface.step(e, 0.0).s;
        if name == "ISS" {
            integral += PERIOD_S * e;
            g += k1 * integral;
        }
        e += PERIOD_S * (s - g);
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let json_out = std::env::args().skip(1).any(|a| a == "--json");
    let f = seed002().fig4;
    let n = (f.duration_s / PERIOD_S).round() as usize;
    let cases = [("printed", f.k1, f.k2), ("swapped", f.k2, f.k1)];
    let mut results = serde_json::Map::new();
    let mut curves = Vec::new();
    for (label, k1, k2) in cases {
        let mut case = serde_json::Map::new();
        if !json_out {
            println!(
                "\nFig. 4, {label} gains: k1 = {k1}, k2 = {k2}, ξ = {}, a = {}, s = {}",
                f.xi, f.a, f.s
            );
            let head: String = TIMES_S
                .iter()
                .map(|t| format!(" {:>9}", format!("e({t})")))
                .collect();
            println!("{:<9}{head} {:>9} {:>9}", "surface", "peak", "undershoot");
        }
        let mut traces = Vec::new();
        for name in NAMES {
            let e = trajectory(name, k1, k2, f.xi, f.a, f.s, n);
            let at: Vec<f64> = TIMES_S
                .iter()
                .map(|t| e[(t / PERIOD_S).round() as usize])
                .collect();
            let peak = e.iter().copied().fold(f64::MIN, f64::max);
            let undershoot = e.iter().copied().fold(0.0, f64::min);
            if !json_out {
                let cols: String = at.iter().map(|x| format!(" {x:>9.5}")).collect();
                println!("{name:<9}{cols} {peak:>9.5} {undershoot:>9.5}");
            }
            let times: serde_json::Map<_, _> = TIMES_S
                .iter()
                .zip(&at)
                .map(|(t, x)| (t.to_string(), json!(x)))
                .collect();
            case.insert(
                name.into(),
                json!({"e_at_s": times, "peak": peak, "undershoot": undershoot}),
            );
            traces.push((name, e));
        }
        results.insert(label.into(), json!({"k1": k1, "k2": k2, "surfaces": case}));
        curves.push((format!("{label}: k1 = {k1}, k2 = {k2}"), traces));
    }
    plot(&curves, &format!("{OUT_DIR}/sliding_surfaces.png"))?;
    if json_out {
        println!(
            "{}",
            json!({"period_s": PERIOD_S, "xi": f.xi, "a": f.a, "s": f.s, "cases": results})
        );
    } else {
        println!("\nwrote {OUT_DIR}/sliding_surfaces.png");
    }
    Ok(())
}

type Curves = [(String, Vec<(&'static str, Vec<f64>)>)];

fn plot(curves: &Curves, path: &str) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(OUT_DIR)?;
    let root = BitMapBackend::new(path, (1100, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let rows = root.split_evenly((curves.len(), 2));
    let colours = [BLUE, RED, MAGENTA, GREEN];
    for (i, (title, traces)) in curves.iter().enumerate() {
        // Left: the whole run; right: the window 1.4-1.5 s the paper enlarges.
        for (j, (from_s, to_s)) in [(0.0, 1.5), (1.4, 1.5)].into_iter().enumerate() {
            let (a, b) = ((from_s / PERIOD_S) as usize, (to_s / PERIOD_S) as usize);
            // The enlarged window leaves out LSS, which sits far off at 1/k2.
            let shown: Vec<_> = traces
                .iter()
                .filter(|(name, _)| j == 0 || *name != "LSS")
                .collect();
            let vals = shown.iter().flat_map(|(_, e)| e[a..=b].iter().copied());
            let (lo, hi) = vals.fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(x), hi.max(x)));
            let pad = 0.05 * (hi - lo).max(1e-9);
            let caption = if j == 0 {
                title.clone()
            } else {
                "1.4-1.5 s (LSS off scale)".to_string()
            };
            let mut chart = ChartBuilder::on(&rows[2 * i + j])
                .caption(caption, ("sans-serif", 18))
                .margin(8)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(from_s..to_s, lo - pad..hi + pad)?;
            chart
                .configure_mesh()
                .x_desc("t [s]")
                .y_desc("e")
                .x_labels(6)
                .y_labels(6)
                .draw()?;
            for ((name, e), colour) in traces
                .iter()
                .zip(colours)
                .filter(|((n, _), _)| shown.iter().any(|(m, _)| m == n))
            {
                let pts = (a..=b).map(|k| (k as f64 * PERIOD_S, e[k]));
                chart
                    .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
                    .label(*name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}
