//! The self-tuning session: experiments with the gains the Gauss-Newton tuner proposes, the
//! update from the model and each measured error, and the iteration table.

use control::ismc::gradient::{SensitivityModel, gradients_forward};
use control::ismc::self_tuning::{Iteration, SelfTuner, StepKind, TunerConfig, Verdict};
use control::ismc::{IsmcGains, IsmcMode};
use serde::Serialize;

use crate::experiment::{Experiment, LawKnowledge, Measured};

/// One row of the table: the tuner's iteration and where its experiment ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Row {
    /// The iteration.
    #[serde(flatten)]
    pub it: Iteration,
    /// The daemon's gains version of the experiment (0 in simulation).
    pub version: u64,
    /// The cycle those gains took effect.
    pub first_cycle: u64,
}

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

/// The tuner with its model knowledge.
pub struct Tuning {
    model: SensitivityModel,
    mode: IsmcMode,
    tuner: SelfTuner,
}

impl Tuning {
    /// A fresh tuner for the law of `k`.
    pub fn new(k: &LawKnowledge, cfg: TunerConfig) -> Result<Self, String> {
        if k.spec.mode == IsmcMode::Pd {
            return Err("the daemon's ISMC runs in PD mode: κ and ε do nothing to tune".into());
        }
        Ok(Self {
            model: SensitivityModel::new(&k.model, k.spec.derivative).map_err(|e| e.0)?,
            mode: k.spec.mode,
            tuner: SelfTuner::new(cfg),
        })
    }

    /// The update from one experiment: the forward gradients from its σ, then (24).
    pub fn observe(&mut self, m: &Measured) -> Row {
        let grads = gradients_forward(&self.model, &m.sigma, m.gains, self.mode, m.window.clone());
        Row {
            it: self.tuner.observe(m.gains, m.window_error(), grads),
            version: m.version,
            first_cycle: m.first_cycle,
        }
    }
}

/// Runs `iterations` experiments from `start`; `on_row` sees each row as it is made.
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
        gains = row.it.next;
        rows.push(row);
    }
    Ok(rows)
}

/// The best accepted row.
pub fn best(rows: &[Row]) -> Option<&Row> {
    rows.iter()
        .filter(|r| r.it.verdict == Verdict::Accepted)
        .min_by(|a, b| a.it.cost.total_cmp(&b.it.cost))
}

/// The iteration table, and the best gains and the next update under it.
pub fn print_table(rows: &[Row]) {
    println!(
        "{:>3} {:>9} {:>9} {:>12} {:>7} {:>4} {:>9} {:>9} {:>7}",
        "k", "κ [N]", "ε [m/s]", "J [m²]", "verdict", "step", "next κ", "next ε", "version"
    );
    for r in rows {
        let it = &r.it;
        println!(
            "{:>3} {:>9.3} {:>9.6} {:>12.5e} {:>7} {:>4} {:>9.3} {:>9.6} {:>7}",
            it.k,
            it.tried.kappa(),
            it.tried.eps(),
            it.cost,
            if it.verdict == Verdict::Accepted {
                "accept"
            } else {
                "reject"
            },
            if it.kind == StepKind::GaussNewton {
                "GN"
            } else {
                "LM"
            },
            it.next.kappa(),
            it.next.eps(),
            r.version
        );
    }
    if let Some(b) = best(rows) {
        println!(
            "best: κ = {:.3} N, ε = {:.6} m/s, J = {:.5e} m² (κ/ε = {:.0} N·s/m)",
            b.it.tried.kappa(),
            b.it.tried.eps(),
            b.it.cost,
            b.it.tried.kappa() / b.it.tried.eps()
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::Simulated;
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
            .filter(|r| r.it.verdict == Verdict::Accepted)
            .map(|r| r.it.cost)
            .collect();
        assert!(accepted.windows(2).all(|w| w[1] < w[0]), "{accepted:?}");
        assert!(
            accepted.last().unwrap() < &(0.6 * accepted[0]),
            "{accepted:?}"
        );
        let b = cfg.bounds;
        assert!(
            rows.iter()
                .all(|r| (b.kappa_min..=b.kappa_max).contains(&r.it.next.kappa())
                    && (b.eps_min..=b.eps_max).contains(&r.it.next.eps()))
        );
    }

    #[test]
    fn beta_outside_zero_one_is_refused() {
        assert!(config(0.0).is_err() && config(1.5).is_err() && config(f64::NAN).is_err());
    }
}
