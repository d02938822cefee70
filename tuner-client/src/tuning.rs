//! The self-tuning session: experiments with the gains the tuner proposes, the update from
//! the model and each measured error, and the iteration table.
//!
//! Two phases. J(κ, ε) of the wafer exchange is a valley: inside the boundary layer the law is
//! linear with gain κ/ε, and J falls as that gain rises until the boundary-layer loop loses
//! stability (`control::ismc::stability`; past it the loop chatters and J is rough); along
//! that edge J falls with κ, which bounds the force while σ is saturated. Gauss-Newton only
//! sees the local slope and stalls on the flat, low-κ side (from Fig. 5's κ = 20 corners at
//! κ ≈ 27, 4.6× the least cost). So the session first measures the start and a coarse scan
//! of κ along κ/ε just inside the limit, then runs seed 000's Gauss-Newton update from the
//! best of them, bounded by the limit too.

use std::collections::VecDeque;

use control::ismc::gradient::{ErrorGradients, SensitivityModel, gradients_forward};
use control::ismc::self_tuning::{GainBounds, SelfTuner, StepKind, TunerConfig, Verdict};
use control::ismc::{IsmcGains, IsmcMode};
use serde::Serialize;

use crate::experiment::{Experiment, LawKnowledge, Measured};

/// Experiments of the scan along the valley (after the start's).
pub const SCAN_POINTS: usize = 4;

/// The scan's κ/ε as a fraction of the limit: inside it, so that no scan experiment chatters
/// (on the seed-000 stage J at 0.9 and 1.0 of the limit differs by < 0.1 % at κ = 150 N).
const SCAN_OF_LIMIT: f64 = 0.9;

/// Gauss-Newton's largest κ/ε, as a fraction of the limit. At the limit itself the boundary
/// layer is marginally stable: on the perturbed stage the mean J of 4 runs of the same gains
/// there varied by 12 % from session to session, and past it single runs by 2×. 5 % inside
/// keeps the tuner off that edge where the model's limit is a little off the stage's, and
/// costs nothing where J's least along the edge lies inside it (seed 000: at 0.93).
const GN_OF_LIMIT: f64 = 0.95;

/// How the gains of the next experiment were chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Step {
    /// The next point of the scan along the valley.
    Scan,
    /// Gauss-Newton, eq. (24).
    GaussNewton,
    /// Levenberg-Marquardt (PᵀP ill-conditioned).
    LevenbergMarquardt,
}

impl From<StepKind> for Step {
    fn from(k: StepKind) -> Self {
        match k {
            StepKind::GaussNewton => Step::GaussNewton,
            StepKind::LevenbergMarquardt => Step::LevenbergMarquardt,
        }
    }
}

/// One row of the table: an experiment, its verdict, the gains chosen next, and where it ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    /// Experiment number, from 0.
    pub k: usize,
    /// The gains the experiment ran with.
    pub tried: IsmcGains,
    /// J = Σ e² over the window, m².
    pub cost: f64,
    /// Accepted: the least J so far (the tuner steps from here); rejected: not.
    pub verdict: Verdict,
    /// The gains for the next experiment.
    pub next: IsmcGains,
    /// How `next` was chosen.
    pub step: Step,
    /// β of a Gauss-Newton step.
    pub beta: Option<f64>,
    /// Condition number of the scaled PᵀP of a Gauss-Newton step.
    pub condition: Option<f64>,
    /// The daemon's gains version of the experiment (0 in simulation).
    pub version: u64,
    /// The cycle those gains took effect.
    pub first_cycle: u64,
}

/// β of `tune` and `offline` for ISMC unless given.
pub const BETA: f64 = 0.4;

/// The tuner's settings: damping β, the default trust region and Fig. 5's bounds.
pub fn config(beta: f64) -> Result<TunerConfig, String> {
    if !(beta > 0.0 && beta <= 1.0) {
        return Err(format!("--beta must be in (0, 1], got {beta}"));
    }
    Ok(TunerConfig {
        beta,
        ..TunerConfig::default()
    })
}

/// `SCAN_POINTS` gains along κ/ε = `ratio`, κ evenly over the bounds up to their largest.
fn valley(b: &GainBounds, ratio: f64) -> VecDeque<IsmcGains> {
    (1..=SCAN_POINTS)
        .map(|i| {
            let kappa = b.kappa_min + (b.kappa_max - b.kappa_min) * i as f64 / SCAN_POINTS as f64;
            b.project(kappa, kappa / ratio)
        })
        .collect()
}

/// The best experiment of the scan: what Gauss-Newton starts from.
struct Candidate {
    gains: IsmcGains,
    e: Vec<f64>,
    grads: ErrorGradients,
    cost: f64,
}

/// The tuner with its model knowledge: a state machine told what each experiment measured,
/// saying what to try next. Pure, so that `offline` replays a session's decisions exactly.
pub struct Tuning {
    model: SensitivityModel,
    mode: IsmcMode,
    cfg: TunerConfig,
    /// κ/ε at the boundary-layer stability limit of the model, if it has one.
    limit: Option<f64>,
    /// The scan still to run (filled at the first experiment); None once Gauss-Newton runs.
    scan: Option<VecDeque<IsmcGains>>,
    best: Option<Candidate>,
    tuner: SelfTuner,
    k: usize,
}

impl Tuning {
    /// A fresh tuner for the law of `k`.
    pub fn new(k: &LawKnowledge, mut cfg: TunerConfig) -> Result<Self, String> {
        if k.spec.mode == IsmcMode::Pd {
            return Err("the daemon's ISMC runs in PD mode: κ and ε do nothing to tune".into());
        }
        let limit = k.kappa_over_eps_limit(0.0)?;
        // Gauss-Newton stays inside the limit too: past it J is rough (`GainBounds`).
        cfg.bounds.max_kappa_over_eps = limit.map(|l| GN_OF_LIMIT * l);
        Ok(Self {
            model: SensitivityModel::new(&k.model, k.spec.derivative).map_err(|e| e.0)?,
            mode: k.spec.mode,
            cfg,
            limit,
            scan: Some(VecDeque::new()),
            best: None,
            tuner: SelfTuner::new(cfg),
            k: 0,
        })
    }

    fn gradients(&self, m: &Measured) -> ErrorGradients {
        gradients_forward(&self.model, &m.sigma, m.gains, self.mode, m.window.clone())
    }

    /// The row of one experiment, and what to try next.
    pub fn observe(&mut self, m: &Measured) -> Row {
        let k = self.k;
        self.k += 1;
        let row = |verdict, next, step, beta, condition, cost| Row {
            k,
            tried: m.gains,
            cost,
            verdict,
            next,
            step,
            beta,
            condition,
            version: m.version,
            first_cycle: m.first_cycle,
        };
        let Some(scan) = self.scan.as_mut() else {
            let it = self
                .tuner
                .observe(m.gains, m.window_error(), self.gradients(m));
            let step = it.kind.into();
            return row(
                it.verdict,
                it.next,
                step,
                Some(it.beta),
                Some(it.condition),
                it.cost,
            );
        };
        if k == 0 {
            // Along the edge of stability; without one, along the start's own ratio.
            let ratio = self
                .limit
                .map_or(m.gains.kappa() / m.gains.eps(), |l| SCAN_OF_LIMIT * l);
            *scan = valley(&self.cfg.bounds, ratio);
            // The start stands for a point of the scan that it is.
            scan.retain(|g| *g != m.gains);
        }
        let next = scan.pop_front();
        let cost: f64 = m.window_error().iter().map(|x| x * x).sum();
        let improved = self.best.as_ref().is_none_or(|b| cost < b.cost);
        if improved {
            self.best = Some(Candidate {
                gains: m.gains,
                e: m.window_error().to_vec(),
                grads: self.gradients(m),
                cost,
            });
        }
        let verdict = if improved {
            Verdict::Accepted
        } else {
            Verdict::Rejected
        };
        if let Some(next) = next {
            return row(verdict, next, Step::Scan, None, None, cost);
        }
        // The scan is over: Gauss-Newton from its best.
        self.scan = None;
        let b = self.best.take().expect("the first experiment set it");
        let it = self.tuner.observe(b.gains, &b.e, b.grads);
        row(
            verdict,
            it.next,
            it.kind.into(),
            Some(it.beta),
            Some(it.condition),
            cost,
        )
    }
}

/// Runs up to `iterations` experiments from `start`, fewer if the update proposes the gains
/// just tried (converged: [`SelfTuner::observe`] proposes a rejected point again only where
/// it is the best); `on_row` sees each row as it is made.
pub fn tune(
    exp: &mut dyn Experiment,
    mut tuning: Tuning,
    start: IsmcGains,
    iterations: usize,
    mut on_row: impl FnMut(&Row),
) -> Result<Vec<Row>, String> {
    let mut gains = start;
    let mut rows = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let row = tuning.observe(&exp.run(gains)?);
        on_row(&row);
        gains = row.next;
        rows.push(row);
        // Nothing is left to learn; and so a trial followed by one of the same gains is a
        // live tuner's repeat of a disturbed run, which is how offline tells them.
        if row.next == row.tried {
            break;
        }
    }
    Ok(rows)
}

/// The best accepted row.
pub fn best(rows: &[Row]) -> Option<&Row> {
    rows.iter()
        .filter(|r| r.verdict == Verdict::Accepted)
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
}

/// The iteration table, and the best gains and the next update under it.
pub fn print_table(rows: &[Row]) {
    println!(
        "{:>3} {:>9} {:>9} {:>12} {:>7} {:>4} {:>9} {:>9} {:>7}",
        "k", "κ [N]", "ε [m/s]", "J [m²]", "verdict", "step", "next κ", "next ε", "version"
    );
    for r in rows {
        println!(
            "{:>3} {:>9.3} {:>9.6} {:>12.5e} {:>7} {:>4} {:>9.3} {:>9.6} {:>7}",
            r.k,
            r.tried.kappa(),
            r.tried.eps(),
            r.cost,
            if r.verdict == Verdict::Accepted {
                "accept"
            } else {
                "reject"
            },
            match r.step {
                Step::Scan => "scan",
                Step::GaussNewton => "GN",
                Step::LevenbergMarquardt => "LM",
            },
            r.next.kappa(),
            r.next.eps(),
            r.version
        );
    }
    if let Some(b) = best(rows) {
        println!(
            "best: κ = {:.3} N, ε = {:.6} m/s, J = {:.5e} m² (κ/ε = {:.0} N·s/m)",
            b.tried.kappa(),
            b.tried.eps(),
            b.cost,
            b.tried.kappa() / b.tried.eps()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::{Experiment, Simulated};
    use control::ismc::wafer_exchange::WaferExchange;

    #[test]
    fn tuning_the_wafer_exchange_in_simulation_lowers_the_cost_inside_the_bounds() {
        let knowledge = LawKnowledge::shipped();
        let mut sim = Simulated {
            knowledge: knowledge.clone(),
            exp: WaferExchange::default(),
        };
        let cfg = config(0.4).unwrap();
        let start = IsmcGains::new(140.0, 0.015).unwrap();
        let rows = tune(
            &mut sim,
            Tuning::new(&knowledge, cfg).unwrap(),
            start,
            15,
            |_| {},
        )
        .unwrap();
        let accepted: Vec<f64> = rows
            .iter()
            .filter(|r| r.verdict == Verdict::Accepted)
            .map(|r| r.cost)
            .collect();
        assert!(accepted.windows(2).all(|w| w[1] < w[0]), "{accepted:?}");
        assert!(
            accepted.last().unwrap() < &(0.6 * accepted[0]),
            "{accepted:?}"
        );
        let b = cfg.bounds;
        assert!(
            rows.iter()
                .all(|r| (b.kappa_min..=b.kappa_max).contains(&r.next.kappa())
                    && (b.eps_min..=b.eps_max).contains(&r.next.eps()))
        );
    }

    #[test]
    fn every_start_of_fig5_and_the_shipped_gains_end_within_5_percent_of_the_least_cost_on_the_grid()
     {
        let knowledge = LawKnowledge::shipped();
        let mut sim = Simulated {
            knowledge: knowledge.clone(),
            exp: WaferExchange::default(),
        };
        let cost = |sim: &mut Simulated, g| -> f64 {
            sim.run(g)
                .unwrap()
                .window_error()
                .iter()
                .map(|x| x * x)
                .sum()
        };
        let mut least = f64::INFINITY;
        for k in crate::sweep::parse_range(crate::sweep::KAPPA_GRID).unwrap() {
            for e in crate::sweep::parse_range(crate::sweep::EPS_GRID).unwrap() {
                least = least.min(cost(&mut sim, IsmcGains::new(k, e).unwrap()));
            }
        }
        let mut starts: Vec<IsmcGains> = crate::sweep::FIG5_STARTS
            .iter()
            .map(|s| crate::sweep::parse_gains(s).unwrap())
            .collect();
        starts.push(IsmcGains::new(40.0, 0.02).unwrap());
        for start in starts {
            let tuning = Tuning::new(&knowledge, config(0.4).unwrap()).unwrap();
            let rows = tune(&mut sim, tuning, start, 40, |_| {}).unwrap();
            let b = best(&rows).unwrap();
            assert!(
                b.cost <= 1.05 * least,
                "from {start:?}: J {:e} at {:?}, the grid's least {least:e}",
                b.cost,
                b.tried
            );
            // No gains are tried twice in a row: offline tells a live repeat by that.
            assert!(
                rows.windows(2).all(|w| w[1].tried != w[0].tried),
                "from {start:?}: {rows:#?}"
            );
            let last = rows.last().unwrap();
            assert!(rows.len() == 40 || last.next == last.tried, "{rows:#?}");
            // The scan came first, then only Gauss-Newton steps.
            let steps: Vec<Step> = rows.iter().map(|r| r.step).collect();
            assert!(
                steps[..SCAN_POINTS].iter().all(|s| *s == Step::Scan),
                "{steps:?}"
            );
            assert!(
                steps[SCAN_POINTS..].iter().all(|s| *s != Step::Scan),
                "{steps:?}"
            );
        }
    }

    #[test]
    fn beta_outside_zero_one_is_refused() {
        assert!(config(0.0).is_err() && config(1.5).is_err() && config(f64::NAN).is_err());
    }
}
