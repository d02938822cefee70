//! Gauss-Newton self-tuning of (κ, ε) (seed 000, eq. 24, as corrected in `models/seed000.md`).
//!
//! p_{k+1} = p_k − β (PᵀP)⁻¹ Pᵀ e, P = [∂e/∂κ ∂e/∂ε] over the window. The printed (24)
//! has a plus sign and would step uphill. PᵀP is formed in scaled coordinates (each parameter divided by
//! its current size, κ floored at 1 N) because κ ~ 100 N and ε ~ 0.005 m/s differ by 10⁴;
//! when it is still ill-conditioned (σ never leaves the boundary layer, so only κ/ε
//! matters and the columns of P are parallel) a Levenberg-Marquardt step is taken instead
//! (footnote 1). Every step is projected into the bounds, and a step is accepted only if
//! the experiment it leads to lowers J; otherwise the tuner goes back to the best gains
//! and halves β.

use serde::Serialize;

use crate::ismc::IsmcGains;
use crate::ismc::gradient::ErrorGradients;

/// Where the tuner may put the gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GainBounds {
    /// Smallest κ, N (≥ 0).
    pub kappa_min: f64,
    /// Largest κ, N.
    pub kappa_max: f64,
    /// Smallest ε, m/s (> 0).
    pub eps_min: f64,
    /// Largest ε, m/s.
    pub eps_max: f64,
    /// Largest κ/ε, N·s/m: the boundary-layer stability limit of the model
    /// (`crate::ismc::stability`), past which the loop chatters and J is a lottery (on the
    /// perturbed wafer stage over IPC one gain pair gave 5.7e-8 to 1.2e-7 m² in 8 runs), so
    /// that the best of many experiments there is a lucky draw, not better gains.
    pub max_kappa_over_eps: Option<f64>,
}

impl Default for GainBounds {
    /// Fig. 5's axes: κ ∈ [0, 150], ε ∈ [0.001, 0.02]; no limit on κ/ε.
    fn default() -> Self {
        Self {
            kappa_min: 0.0,
            kappa_max: 150.0,
            eps_min: 0.001,
            eps_max: 0.02,
            max_kappa_over_eps: None,
        }
    }
}

impl GainBounds {
    /// The nearest gains inside the bounds: past the κ/ε limit, ε raised to it (J falls with
    /// κ along the limit, so κ is kept where ε can be).
    pub fn project(&self, kappa: f64, eps: f64) -> IsmcGains {
        let kappa = kappa.clamp(self.kappa_min, self.kappa_max);
        let mut eps = eps.clamp(self.eps_min, self.eps_max);
        let Some(limit) = self.max_kappa_over_eps else {
            return IsmcGains { kappa, eps };
        };
        if kappa > limit * eps {
            eps = (kappa / limit).min(self.eps_max);
        }
        IsmcGains {
            kappa: kappa.min(limit * eps),
            eps,
        }
    }
}

/// Tuning parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TunerConfig {
    /// β, the damping of (24), 0 < β ≤ 1 (0.4 in the paper).
    pub beta: f64,
    /// Above this condition number of the scaled PᵀP, Levenberg-Marquardt.
    pub max_condition: f64,
    /// μ = lm_damping · trace(PᵀP)/2 added to the diagonal in a Levenberg-Marquardt step.
    pub lm_damping: f64,
    /// Largest change of either gain in one undamped step (before β), relative to its current
    /// size: a trust region, because J is rough where the loop chatters (κ/ε past the boundary-layer limit)
    /// and the linearised error predicts only locally there.
    pub max_relative_step: f64,
    /// Bounds on the gains.
    pub bounds: GainBounds,
}

impl Default for TunerConfig {
    fn default() -> Self {
        Self {
            beta: 0.4,
            max_condition: 1e8,
            lm_damping: 1e-2,
            max_relative_step: 0.5,
            bounds: GainBounds::default(),
        }
    }
}

/// Which kind of step was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StepKind {
    /// Gauss-Newton.
    GaussNewton,
    /// Levenberg-Marquardt (PᵀP ill-conditioned).
    LevenbergMarquardt,
}

/// One computed update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Update {
    /// The gains to try next (inside the bounds).
    pub gains: IsmcGains,
    /// What kind of step.
    pub kind: StepKind,
    /// Condition number of the scaled PᵀP.
    pub condition: f64,
}

/// One Gauss-Newton (or Levenberg-Marquardt) update from the gains an experiment ran with,
/// its windowed error and the error gradients.
pub fn update(
    gains: IsmcGains,
    e: &[f64],
    grads: &ErrorGradients,
    beta: f64,
    cfg: &TunerConfig,
) -> Update {
    let scale = [gains.kappa.abs().max(1.0), gains.eps];
    let (mut h, mut g) = ([[0.0; 2]; 2], [0.0; 2]);
    for ((&ek, &pk), &pe) in e.iter().zip(&grads.de_dkappa).zip(&grads.de_deps) {
        let p = [pk * scale[0], pe * scale[1]];
        for i in 0..2 {
            g[i] += p[i] * ek;
            for j in 0..2 {
                h[i][j] += p[i] * p[j];
            }
        }
    }
    // Eigenvalues of the symmetric 2×2 PᵀP.
    let (tr, det) = (h[0][0] + h[1][1], h[0][0] * h[1][1] - h[0][1] * h[1][0]);
    let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
    let (l_max, l_min) = (0.5 * tr + disc, 0.5 * tr - disc);
    let condition = if l_min > 0.0 {
        l_max / l_min
    } else {
        f64::INFINITY
    };
    let kind = if condition <= cfg.max_condition {
        StepKind::GaussNewton
    } else {
        StepKind::LevenbergMarquardt
    };
    if kind == StepKind::LevenbergMarquardt {
        let mu = cfg.lm_damping * 0.5 * tr;
        h[0][0] += mu;
        h[1][1] += mu;
    }
    let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
    if !(det > 0.0 && det.is_finite()) {
        // No information in the gradients (e.g. PD mode): stay.
        return Update {
            gains,
            kind,
            condition,
        };
    }
    // The full step minimises the linearised cost inside a box: the trust region (each gain
    // by at most `max_relative_step` of its size) intersected with the bounds, both taken on
    // the undamped step so that β then shortens a step that already fits. A box, not a
    // scaled-down vector: a direction the error hardly sees (ε while σ is saturated) wants
    // a huge step, and shrinking the whole vector to fit it would stall the other gain.
    let current = [gains.kappa, gains.eps];
    let (lo_b, hi_b) = (
        [cfg.bounds.kappa_min, cfg.bounds.eps_min],
        [cfg.bounds.kappa_max, cfg.bounds.eps_max],
    );
    let r = cfg.max_relative_step;
    let lo = [0, 1].map(|i| {
        ((lo_b[i] - current[i]) / (beta * scale[i]))
            .max(-r)
            .min(0.0)
    });
    let hi = [0, 1].map(|i| ((hi_b[i] - current[i]) / (beta * scale[i])).min(r).max(0.0));
    let step = box_minimum(&h, &g, lo, hi);
    let next = cfg.bounds.project(
        current[0] + beta * scale[0] * step[0],
        current[1] + beta * scale[1] * step[1],
    );
    Update {
        gains: next,
        kind,
        condition,
    }
}

/// The minimiser of q(δ) = 2gᵀδ + δᵀHδ (the linearised change of J) over the box lo ≤ δ ≤ hi,
/// H positive definite. q is convex: the minimum is the free one if it lies inside, else on
/// an edge, where it is the 1-D minimiser clamped to that edge.
fn box_minimum(h: &[[f64; 2]; 2], g: &[f64; 2], lo: [f64; 2], hi: [f64; 2]) -> [f64; 2] {
    let det = h[0][0] * h[1][1] - h[0][1] * h[1][0];
    let free = [
        -(h[1][1] * g[0] - h[0][1] * g[1]) / det,
        -(-h[1][0] * g[0] + h[0][0] * g[1]) / det,
    ];
    if (0..2).all(|i| free[i] >= lo[i] && free[i] <= hi[i]) {
        return free;
    }
    let q = |d: [f64; 2]| {
        2.0 * (g[0] * d[0] + g[1] * d[1])
            + h[0][0] * d[0] * d[0]
            + 2.0 * h[0][1] * d[0] * d[1]
            + h[1][1] * d[1] * d[1]
    };
    let mut best = [0.0; 2];
    for held in 0..2 {
        let other = 1 - held;
        for edge in [lo[held], hi[held]] {
            let mut d = [0.0; 2];
            d[held] = edge;
            d[other] = if h[other][other] > 0.0 {
                (-(g[other] + h[other][held] * edge) / h[other][other]).clamp(lo[other], hi[other])
            } else {
                0.0
            };
            if q(d) < q(best) {
                best = d;
            }
        }
    }
    best
}

/// Whether the gains just tried became the new best.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// J went down (or this was the first experiment): stepped from here.
    Accepted,
    /// J did not go down: back to the best gains with β halved.
    Rejected,
}

/// One row of the iteration table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Iteration {
    /// Iteration number, from 0.
    pub k: usize,
    /// The gains the experiment ran with.
    pub tried: IsmcGains,
    /// J = Σ e² over the window, m².
    pub cost: f64,
    /// Accepted or rejected.
    pub verdict: Verdict,
    /// The gains for the next experiment.
    pub next: IsmcGains,
    /// The kind of the step to `next`.
    pub kind: StepKind,
    /// β used for that step.
    pub beta: f64,
    /// Condition number of the scaled PᵀP.
    pub condition: f64,
}

#[derive(Debug, Clone)]
struct Best {
    gains: IsmcGains,
    cost: f64,
    e: Vec<f64>,
    grads: ErrorGradients,
}

/// Most halvings of β in one observation: 2⁻⁴⁰ of a step is no step (the best gains were
/// tried again and rejected: the tuner is where it started).
const MAX_HALVINGS: u32 = 40;

/// The self-tuning loop as a state machine: it is told what each experiment measured and
/// says what to try next. The experiments (simulated, or on the machine over IPC) are the
/// caller's.
#[derive(Debug, Clone)]
pub struct SelfTuner {
    cfg: TunerConfig,
    beta: f64,
    best: Option<Best>,
    k: usize,
}

impl SelfTuner {
    /// A tuner that has seen nothing yet.
    pub fn new(cfg: TunerConfig) -> Self {
        Self {
            cfg,
            beta: cfg.beta,
            best: None,
            k: 0,
        }
    }

    /// The best gains seen so far and their cost.
    pub fn best(&self) -> Option<(IsmcGains, f64)> {
        self.best.as_ref().map(|b| (b.gains, b.cost))
    }

    /// Takes the result of the experiment run with `tried` and returns the iteration row,
    /// whose `next` is the gains for the next experiment: `tried` again only where the step
    /// from the best is projected back onto it (the tuner has converged, on a bound).
    pub fn observe(&mut self, tried: IsmcGains, e: &[f64], grads: ErrorGradients) -> Iteration {
        let cost: f64 = e.iter().map(|x| x * x).sum();
        let improved = self.best.as_ref().is_none_or(|b| cost < b.cost);
        let verdict = if improved {
            self.beta = self.cfg.beta;
            self.best = Some(Best {
                gains: tried,
                cost,
                e: e.to_vec(),
                grads,
            });
            Verdict::Accepted
        } else {
            self.beta *= 0.5;
            Verdict::Rejected
        };
        let best = self.best.as_ref().expect("set above");
        let mut up = update(best.gains, &best.e, &best.grads, self.beta, &self.cfg);
        // A rejected point is not proposed again. A shorter step that still crosses a bound
        // is projected back onto the very gains just rejected; measuring them again would
        // only be rejected again and halve β, so β is halved now, without the experiment.
        // As β shrinks the step ends inside the bounds, or at the best gains.
        let mut halvings = 0;
        while verdict == Verdict::Rejected && up.gains == tried && halvings < MAX_HALVINGS {
            self.beta *= 0.5;
            halvings += 1;
            up = update(best.gains, &best.e, &best.grads, self.beta, &self.cfg);
        }
        let row = Iteration {
            k: self.k,
            tried,
            cost,
            verdict,
            next: up.gains,
            kind: up.kind,
            beta: self.beta,
            condition: up.condition,
        };
        self.k += 1;
        row
    }
}
