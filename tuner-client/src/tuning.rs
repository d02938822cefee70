//! The self-tuning session: experiments with the gains the Gauss-Newton tuner proposes, the
//! update from the model and each measured error, and the iteration table.

use control::ismc::{IsmcGains, IsmcMode};
use control::ismc_gradient::{SensitivityModel, gradients_forward};
use control::self_tuning::{Iteration, SelfTuner, StepKind, TunerConfig, Verdict};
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
            it.tried.kappa,
            it.tried.eps,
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
            it.next.kappa,
            it.next.eps,
            r.version
        );
    }
    if let Some(b) = best(rows) {
        println!(
            "best: κ = {:.3} N, ε = {:.6} m/s, J = {:.5e} m² (κ/ε = {:.0} N·s/m)",
            b.it.tried.kappa,
            b.it.tried.eps,
            b.it.cost,
            b.it.tried.kappa / b.it.tried.eps
        );
    }
}
