//! Seed 000, Fig. 5: the cost J(κ, ε) of the wafer-exchange experiment over the figure's
//! grid, and Gauss-Newton self-tuning (k = 15 iterations, β = 0.4) from four starting points.
//! Prints the grid's least cost and each path, writes out/ismc_tuning.png (the surface with
//! the paths) and out/ismc_tuning.csv (the grid).
//!
//! `cargo run --release -p control --example ismc_tuning [-- --json]`

use control::any_law::IsmcSpec;
use control::ismc::{Derivative, IsmcMode};
use control::models::seed000;
use control::self_tuning::{Iteration, TunerConfig, Verdict};
use control::wafer_exchange::{WaferExchange, tune_in_simulation};
use plotters::prelude::*;
use serde_json::json;

/// Starting points (κ N, ε m/s): near the four corners of the figure's domain.
const STARTS: [(f64, f64); 4] = [(20.0, 0.015), (140.0, 0.015), (20.0, 0.002), (140.0, 0.002)];

fn spec(kappa: f64, eps: f64) -> IsmcSpec {
    IsmcSpec {
        mode: IsmcMode::Smc,
        kappa,
        eps,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let json_out = std::env::args().any(|a| a == "--json");
    let model = seed000();
    let exp = WaferExchange::default();

    let kappas: Vec<f64> = (0..=30).map(|i| 5.0 * i as f64).collect();
    let epss: Vec<f64> = (0..20)
        .map(|i| 0.001 * 20f64.powf(i as f64 / 19.0))
        .collect();
    let grid: Vec<Vec<f64>> = kappas
        .iter()
        .map(|&k| {
            epss.iter()
                .map(|&e| {
                    exp.run(&model, &mut spec(k, e).build(&model).expect("valid"))
                        .cost()
                })
                .collect()
        })
        .collect();
    let (mut bk, mut be, mut bj) = (0, 0, f64::INFINITY);
    for (i, row) in grid.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            if c < bj {
                (bk, be, bj) = (i, j, c);
            }
        }
    }

    let cfg = TunerConfig::default();
    let paths: Vec<Vec<Iteration>> = STARTS
        .iter()
        .map(|&(k, e)| tune_in_simulation(&model, &exp, spec(k, e), 15, cfg))
        .collect::<Result<_, _>>()?;
    let best = |p: &[Iteration]| {
        p.iter()
            .filter(|r| r.verdict == Verdict::Accepted)
            .min_by(|a, b| a.cost.total_cmp(&b.cost))
            .copied()
            .expect("first is accepted")
    };

    std::fs::create_dir_all("out")?;
    let mut csv = String::from("kappa_n,eps_mps,cost_m2\n");
    for (i, row) in grid.iter().enumerate() {
        for (j, c) in row.iter().enumerate() {
            csv += &format!("{},{},{:e}\n", kappas[i], epss[j], c);
        }
    }
    std::fs::write("out/ismc_tuning.csv", csv)?;
    let limit = control::ismc_stability::boundary_layer_gain_limit(
        &model.plant(),
        &model.controller(),
        model.mass_kg(),
        Derivative::Bdf2,
        1e9,
    )?
    .ok_or("no stable boundary-layer gain")?
    .max_kappa_over_eps;
    plot(&kappas, &epss, &grid, &paths, limit, "out/ismc_tuning.png")?;

    if json_out {
        let paths_json: Vec<_> = paths
            .iter()
            .map(|p| {
                let b = best(p);
                json!({"start": {"kappa": p[0].tried.kappa, "eps": p[0].tried.eps}, "end": {"kappa": b.tried.kappa, "eps": b.tried.eps, "cost": b.cost}, "iterations": p})
            })
            .collect();
        let out = json!({"grid_min": {"kappa": kappas[bk], "eps": epss[be], "cost": bj}, "kappa_over_eps_limit": limit, "paths": paths_json, "config": cfg});
        println!("{out}");
        return Ok(());
    }
    println!(
        "Seed 000, Fig. 5: J(κ, ε) over κ ∈ [0, 150] N, ε ∈ [0.001, 0.02] m/s ({} × {} grid)",
        kappas.len(),
        epss.len()
    );
    println!(
        "least cost on the grid: J = {bj:.4e} m² at κ = {}, ε = {:.4} (κ/ε = {:.0})\n",
        kappas[bk],
        epss[be],
        kappas[bk] / epss[be]
    );
    for p in &paths {
        println!("from κ = {}, ε = {}:", p[0].tried.kappa, p[0].tried.eps);
        println!(
            "  {:>3} {:>9} {:>9} {:>12} {:>9} {:>6}",
            "k", "κ [N]", "ε [m/s]", "J [m²]", "verdict", "step"
        );
        for r in p {
            let v = if r.verdict == Verdict::Accepted {
                "accept"
            } else {
                "reject"
            };
            let s = if r.kind == control::self_tuning::StepKind::GaussNewton {
                "GN"
            } else {
                "LM"
            };
            println!(
                "  {:>3} {:>9.2} {:>9.5} {:>12.4e} {:>9} {:>6}",
                r.k, r.tried.kappa, r.tried.eps, r.cost, v, s
            );
        }
        let b = best(p);
        println!(
            "  best: κ = {:.1}, ε = {:.4}, J = {:.4e} (κ/ε = {:.0})\n",
            b.tried.kappa,
            b.tried.eps,
            b.cost,
            b.tried.kappa / b.tried.eps
        );
    }
    println!(
        "boundary-layer stability limit κ/ε = {limit:.0} N·s/m (BDF2): past it the loop chatters and J is rough"
    );
    println!("paper: minima around κ ≈ 115, ε ≈ 0.0045 (κ/ε ≈ 25600)");
    println!("wrote out/ismc_tuning.png and out/ismc_tuning.csv");
    Ok(())
}

fn plot(
    kappas: &[f64],
    epss: &[f64],
    grid: &[Vec<f64>],
    paths: &[Vec<Iteration>],
    limit: f64,
    path: &str,
) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let (ln_min, ln_max) = grid
        .iter()
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &c| {
            (a.min(c.ln()), b.max(c.ln()))
        });
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Seed 000 Fig. 5: J(κ, ε) (blue low, red high); × start, ○ best, -- κ/ε limit",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..150.0, (epss[0]..epss[epss.len() - 1]).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("κ [N]")
        .y_desc("ε [m/s]")
        .draw()?;
    // Cell edges halfway between grid points (geometric in ε).
    let edge = |v: &[f64], i: usize, log: bool| -> (f64, f64) {
        let mid = |a: f64, b: f64| if log { (a * b).sqrt() } else { 0.5 * (a + b) };
        let lo = if i == 0 { v[0] } else { mid(v[i - 1], v[i]) };
        let hi = if i + 1 == v.len() {
            v[i]
        } else {
            mid(v[i], v[i + 1])
        };
        (lo, hi)
    };
    for (i, row) in grid.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            let x = (c.ln() - ln_min) / (ln_max - ln_min);
            // Low cost dark blue, high cost red.
            let colour = HSLColor(0.7 * (1.0 - x), 0.85, 0.3 + 0.3 * x);
            let (k0, k1) = edge(kappas, i, false);
            let (e0, e1) = edge(epss, j, true);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(k0, e0), (k1, e1)],
                colour.filled(),
            )))?;
        }
    }
    // κ/ε at the boundary-layer stability limit: below and right of it the loop chatters.
    let line = epss
        .iter()
        .map(|&e| (limit * e, e))
        .filter(|(k, _)| *k <= 150.0);
    chart.draw_series(DashedLineSeries::new(line, 8, 5, WHITE.stroke_width(2)))?;
    for p in paths {
        // The path of accepted gains as a line; rejected tries as dots.
        let accepted: Vec<(f64, f64)> = p
            .iter()
            .filter(|r| r.verdict == Verdict::Accepted)
            .map(|r| (r.tried.kappa, r.tried.eps))
            .collect();
        chart.draw_series(LineSeries::new(accepted.clone(), WHITE.stroke_width(2)))?;
        chart.draw_series(
            p.iter()
                .filter(|r| r.verdict == Verdict::Rejected)
                .map(|r| Circle::new((r.tried.kappa, r.tried.eps), 2, WHITE.filled())),
        )?;
        chart.draw_series(std::iter::once(Cross::new(
            accepted[0],
            8,
            WHITE.stroke_width(3),
        )))?;
        let b = p
            .iter()
            .filter(|r| r.verdict == Verdict::Accepted)
            .min_by(|a, b| a.cost.total_cmp(&b.cost))
            .expect("accepted");
        chart.draw_series(std::iter::once(Circle::new(
            (b.tried.kappa, b.tried.eps),
            7,
            WHITE.stroke_width(3),
        )))?;
    }
    root.present()?;
    Ok(())
}
