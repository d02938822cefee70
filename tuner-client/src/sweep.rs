//! Fig. 5 from experiments: J over a (κ, ε) grid, the tuning paths of several starting
//! points, written as CSV, JSON and a PNG contour into one folder.

use std::fmt::Write as _;

use control::ismc::IsmcGains;
use control::ismc::self_tuning::{TunerConfig, Verdict};
use indicatif::{ProgressBar, ProgressStyle};

use crate::experiment::{Experiment, LawKnowledge};
use crate::plot::{Grid, Path, fig5};
use crate::tuning::{Row, Tuning, best, tune};

/// Fig. 5's grid: κ, N, and ε, m/s, as `A:B:N`.
pub const KAPPA_GRID: &str = "0:150:16";
/// See [`KAPPA_GRID`].
pub const EPS_GRID: &str = "0.001:0.02:12";
/// Fig. 5's four starting points, `KAPPA,EPS`.
pub const FIG5_STARTS: [&str; 4] = ["20,0.015", "140,0.015", "20,0.002", "140,0.002"];

/// `A:B:N`: N values from A to B, evenly spaced.
pub fn parse_range(s: &str) -> Result<Vec<f64>, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let bad = || format!("{s:?}: expected A:B:N, e.g. 0:150:31");
    let [a, b, n] = parts[..] else {
        return Err(bad());
    };
    let (a, b): (f64, f64) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    let n: usize = n.parse().map_err(|_| bad())?;
    if !(a.is_finite() && b.is_finite() && a < b && n >= 2) {
        return Err(format!("{s:?}: need finite A < B and N ≥ 2"));
    }
    Ok((0..n)
        .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
        .collect())
}

/// `K,E`: one pair of gains.
pub fn parse_gains(s: &str) -> Result<IsmcGains, String> {
    let (k, e) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected KAPPA,EPS, e.g. 20,0.015"))?;
    let k: f64 = k
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: κ is not a number"))?;
    let e: f64 = e
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: ε is not a number"))?;
    IsmcGains::new(k, e).map_err(|e| format!("{s:?}: {}", e.0))
}

/// What to sweep.
pub struct Sweep {
    /// κ values.
    pub kappas: Vec<f64>,
    /// ε values.
    pub epss: Vec<f64>,
    /// Starting points of the tuning paths.
    pub starts: Vec<IsmcGains>,
    /// Iterations per path.
    pub iterations: usize,
    /// β of the update.
    pub beta: f64,
}

pub(crate) fn bar(len: usize, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len as u64);
    pb.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// Runs the grid and the paths on `exp`, writes `dir`/sweep.csv, paths.csv, sweep.json and
/// sweep.png, and prints a summary.
pub fn run(
    exp: &mut dyn Experiment,
    knowledge: &LawKnowledge,
    sweep: &Sweep,
    where_: &str,
    dir: &std::path::Path,
) -> Result<(), String> {
    let cfg = crate::tuning::config(sweep.beta)?;
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let cost = grid_costs(exp, sweep)?;
    let paths = tuning_paths(exp, knowledge, cfg, sweep)?;
    let limit = knowledge.kappa_over_eps_limit(0.0)?;
    let summary = summary_json(where_, sweep, &cost, &paths, limit, cfg);
    let write = |name: &str, text: &str| {
        std::fs::write(dir.join(name), text)
            .map_err(|e| format!("{}: {e}", dir.join(name).display()))
    };
    write("sweep.csv", &grid_csv(sweep, &cost))?;
    write("paths.csv", &paths_csv(&paths))?;
    write("sweep.json", &format!("{summary:#}\n"))?;
    let points = |r: &Row| (r.tried.kappa(), r.tried.eps());
    let drawn: Vec<Path> = paths
        .iter()
        .map(|p| Path {
            accepted: p
                .iter()
                .filter(|r| r.verdict == Verdict::Accepted)
                .map(points)
                .collect(),
            rejected: p
                .iter()
                .filter(|r| r.verdict == Verdict::Rejected)
                .map(points)
                .collect(),
            best: best(p).map(points),
        })
        .collect();
    fig5(
        &Grid {
            x: &sweep.kappas,
            y: &sweep.epss,
            labels: ("κ [N]", "ε [m/s]"),
            cost: &cost,
        },
        &drawn,
        limit,
        &format!("J(κ, ε), {where_} (blue low, red high); × start, ○ best, -- κ/ε limit"),
        &dir.join("sweep.png"),
    )
    .map_err(|e| format!("sweep.png: {e}"))?;
    print_summary(sweep, &cost, &paths, where_);
    println!(
        "wrote {}/sweep.png, sweep.csv, paths.csv, sweep.json",
        dir.display()
    );
    Ok(())
}

/// J at every (κ, ε) of the grid: `cost[i][j]` for `kappas[i]`, `epss[j]`.
fn grid_costs(exp: &mut dyn Experiment, sweep: &Sweep) -> Result<Vec<Vec<f64>>, String> {
    let pb = bar(sweep.kappas.len() * sweep.epss.len(), "grid");
    let mut cost = vec![vec![f64::NAN; sweep.epss.len()]; sweep.kappas.len()];
    for (i, &k) in sweep.kappas.iter().enumerate() {
        for (j, &e) in sweep.epss.iter().enumerate() {
            let gains = IsmcGains::new(k, e).map_err(|e| e.0)?;
            let m = exp.run(gains)?;
            cost[i][j] = m.window_error().iter().map(|x| x * x).sum();
            pb.set_message(format!("κ {k:.1} ε {e:.4} J {:.3e}", cost[i][j]));
            pb.inc(1);
        }
    }
    pb.finish_and_clear();
    Ok(cost)
}

/// The tuning path from each starting point.
fn tuning_paths(
    exp: &mut dyn Experiment,
    knowledge: &LawKnowledge,
    cfg: TunerConfig,
    sweep: &Sweep,
) -> Result<Vec<Vec<Row>>, String> {
    let mut paths: Vec<Vec<Row>> = Vec::new();
    let pb = bar(sweep.starts.len() * sweep.iterations, "paths");
    for &start in &sweep.starts {
        let rows = tune(
            exp,
            Tuning::new(knowledge, cfg)?,
            start,
            sweep.iterations,
            |r| {
                pb.set_message(format!(
                    "κ {:.1} ε {:.4} J {:.3e}",
                    r.tried.kappa(),
                    r.tried.eps(),
                    r.cost
                ));
                pb.inc(1);
            },
        )?;
        paths.push(rows);
    }
    pb.finish_and_clear();
    Ok(paths)
}

fn grid_csv(sweep: &Sweep, cost: &[Vec<f64>]) -> String {
    let mut csv = String::from("kappa_n,eps_mps,cost_m2\n");
    for (i, &k) in sweep.kappas.iter().enumerate() {
        for (j, &e) in sweep.epss.iter().enumerate() {
            let _ = writeln!(csv, "{k},{e},{:e}", cost[i][j]);
        }
    }
    csv
}

fn paths_csv(paths: &[Vec<Row>]) -> String {
    let mut csv =
        String::from("path,k,kappa_n,eps_mps,cost_m2,verdict,next_kappa_n,next_eps_mps\n");
    for (p, rows) in paths.iter().enumerate() {
        for r in rows {
            let _ = writeln!(
                csv,
                "{p},{},{},{},{:e},{:?},{},{}",
                r.k,
                r.tried.kappa(),
                r.tried.eps(),
                r.cost,
                r.verdict,
                r.next.kappa(),
                r.next.eps()
            );
        }
    }
    csv
}

/// sweep.json: the grid's minimum, each path's start and best, and the settings.
fn summary_json(
    where_: &str,
    sweep: &Sweep,
    cost: &[Vec<f64>],
    paths: &[Vec<Row>],
    limit: Option<f64>,
    cfg: TunerConfig,
) -> serde_json::Value {
    let (bi, bj) = argmin(cost);
    serde_json::json!({
        "experiments": where_,
        "grid_min": {"kappa": sweep.kappas[bi], "eps": sweep.epss[bj], "cost": cost[bi][bj]},
        "kappa_over_eps_limit": limit,
        "paths": paths.iter().map(|p| {
            let b = best(p);
            serde_json::json!({
                "start": {"kappa": p[0].tried.kappa(), "eps": p[0].tried.eps()},
                "end": b.map(|b| serde_json::json!({"kappa": b.tried.kappa(), "eps": b.tried.eps(), "cost": b.cost})),
                "iterations": p,
            })
        }).collect::<Vec<_>>(),
        "config": cfg,
    })
}

fn print_summary(sweep: &Sweep, cost: &[Vec<f64>], paths: &[Vec<Row>], where_: &str) {
    let (bi, bj) = argmin(cost);
    println!(
        "J(κ, ε) over κ ∈ [{}, {}] N, ε ∈ [{}, {}] m/s ({} × {} experiments, {where_})",
        sweep.kappas[0],
        sweep.kappas[sweep.kappas.len() - 1],
        sweep.epss[0],
        sweep.epss[sweep.epss.len() - 1],
        sweep.kappas.len(),
        sweep.epss.len()
    );
    println!(
        "least cost on the grid: J = {:.4e} m² at κ = {}, ε = {:.5}",
        cost[bi][bj], sweep.kappas[bi], sweep.epss[bj]
    );
    for p in paths {
        if let Some(b) = best(p) {
            println!(
                "path from κ = {}, ε = {}: best κ = {:.2}, ε = {:.5}, J = {:.4e} after {} iterations",
                p[0].tried.kappa(),
                p[0].tried.eps(),
                b.tried.kappa(),
                b.tried.eps(),
                b.cost,
                p.len()
            );
        }
    }
    println!("paper (Fig. 5): minima around κ ≈ 115 N, ε ≈ 0.0045 m/s");
}

pub(crate) fn argmin(cost: &[Vec<f64>]) -> (usize, usize) {
    let mut at = (0, 0);
    for (i, row) in cost.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            if c < cost[at.0][at.1] || cost[at.0][at.1].is_nan() {
                at = (i, j);
            }
        }
    }
    at
}
