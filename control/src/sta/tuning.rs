//! Self-tuning of PFVSTA on the seed-002 scan (issue 15): Gauss-Newton on the forward
//! sensitivities of [`super::sensitivity`], as the ISMC tuner of seed 000 does for (κ, ε)
//! ([`crate::ismc::self_tuning`]), over any subset of the law's coefficients.
//!
//! The experiment is the scan of Fig. 6 with its noise and step ([`ScanExperiment`]); the
//! cost is J = Σ e² over the moving phases (A/D and scan, every sample weighted alike),
//! e = r − y_measured, the error the loop and a live tuner see (its gradient is unbiased:
//! the noise of sample k is independent of the sensitivity of sample k, which only past
//! noise reaches). The A/D phases are in it so that no phase is tuned at another's cost:
//! with the scanning phases alone the tuner lowered the scan's error by weakening h1, h2,
//! and over IPC the A/D error grew 6× (15 to 90 nm at 10 kHz, 36 to 133 nm at 5 kHz). The sensitivities are computed
//! on the nominal plant K̄, T̄v the law is designed on, as a live tuner must.
//!
//! The update: with P the sensitivities over the window, each column scaled by its
//! parameter's size (floored), δ minimises |e + P δ|² inside a box — the trust region
//! (each parameter by at most a fraction of its size) intersected with the bounds — and
//! the next gains are θ + β·scale·δ. If the scaled PᵀP is ill-conditioned, a
//! Levenberg-Marquardt step. A step is kept only if the experiment it leads to lowers J;
//! otherwise the tuner returns to the best gains, halves β and multiplies the
//! Levenberg-Marquardt damping by 10 (divided by 10 on success): where the loop chatters
//! J is rough, the Gauss-Newton direction can point the wrong way while the gradient still
//! points downhill, and a damped step turns towards the gradient instead of only shrinking.
//! (At 5 kHz with the printed gains, halving β alone stalls within a few per cent of J.)

use nalgebra::{DMatrix, DVector};
use serde::Serialize;

use super::sensitivity::{PfvstaParam, Signals, Smoothing, sensitivities};
use crate::any_law::{LawSpec, PfvstaSpec};
use crate::ismc::self_tuning::{StepKind, Verdict};
use crate::lti::FixedSs;
use crate::models::Seed002;
use crate::scan::ScanPhase;
use crate::seed002_scan::{ScanExperiment, ScanRun};

crate::error::message_error!(
    /// Why a tuning experiment could not run.
    TuningError
);

macro_rules! tuning_error_from {
    ($($t:ty),*) => {$(
        impl From<$t> for TuningError {
            fn from(e: $t) -> Self {
                Self(e.to_string())
            }
        }
    )*};
}
tuning_error_from!(
    crate::ismc::GainsError,
    crate::seed002_scan::ExperimentError,
    crate::fractional::FractionalError,
    crate::models::ModelError
);

/// A parameter the tuner moves, and where it may put it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tuned {
    /// Which parameter.
    pub param: PfvstaParam,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// The step is scaled by max(|θ|, this): a parameter that may reach 0 keeps moving.
    pub scale_floor: f64,
}

/// Tuning parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TunerConfig {
    /// β, the damping of the step, 0 < β ≤ 1.
    pub beta: f64,
    /// Above this condition number of the scaled PᵀP, Levenberg-Marquardt.
    pub max_condition: f64,
    /// μ = λ · trace(PᵀP)/n added to the diagonal in a Levenberg-Marquardt step, with λ at
    /// least this when PᵀP is ill-conditioned.
    pub lm_damping: f64,
    /// Largest change of a parameter in one undamped step, relative to its scale: J is
    /// rough (the switching and the noise) and the linearised error holds only locally.
    pub max_relative_step: f64,
    /// The secant widths of the sensitivities. By default δ_s = 1e-3 m/s, about five times
    /// the RMS of s at the printed gains (1.8e-4 and 1.9e-4 m/s at 10 and 5 kHz): with
    /// 1e-4 (the derivative of the run, nearly) the tuner stalled at 5 kHz, where the loop
    /// chatters and J is rough at the scale of a per cent; 1e-3 and 1e-2 reach the same
    /// gains. δ_e = 1e-9 m, a tenth of the noise σ; 1e-8 gives the same.
    pub smoothing: Smoothing,
}

impl Default for TunerConfig {
    fn default() -> Self {
        Self {
            beta: 0.5,
            max_condition: 1e8,
            lm_damping: 1e-2,
            max_relative_step: 0.5,
            smoothing: Smoothing {
                e_m: 1e-9,
                s_mps: 1e-3,
            },
        }
    }
}

/// One computed update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Update {
    /// The gains to try next (inside the bounds).
    pub spec: PfvstaSpec,
    /// What kind of step.
    pub kind: StepKind,
    /// Condition number of the scaled PᵀP.
    pub condition: f64,
}

/// One Gauss-Newton (or Levenberg-Marquardt) update of the parameters `tuned` from the
/// gains `spec` an experiment ran with, its windowed error `e` and the sensitivities
/// `columns` (one per tuned parameter, over the same window); `damping` is λ (0: Gauss-Newton
/// unless PᵀP is ill-conditioned).
pub fn update(
    spec: &PfvstaSpec,
    tuned: &[Tuned],
    e: &[f64],
    columns: &[Vec<f64>],
    beta: f64,
    damping: f64,
    cfg: &TunerConfig,
) -> Update {
    let n = tuned.len();
    let theta: Vec<f64> = tuned.iter().map(|t| t.param.get(spec)).collect();
    let scale: Vec<f64> = tuned
        .iter()
        .zip(&theta)
        .map(|(t, v)| v.abs().max(t.scale_floor))
        .collect();
    let p = DMatrix::from_fn(e.len(), n, |k, i| columns[i][k] * scale[i]);
    let mut h = p.tr_mul(&p);
    let g = p.tr_mul(&DVector::from_column_slice(e));
    let eig = h.clone().symmetric_eigenvalues();
    let (l_max, l_min) = (eig.max(), eig.min());
    let condition = if l_min > 0.0 {
        l_max / l_min
    } else {
        f64::INFINITY
    };
    let damping = if condition <= cfg.max_condition {
        damping
    } else {
        damping.max(cfg.lm_damping)
    };
    let kind = if damping > 0.0 {
        StepKind::LevenbergMarquardt
    } else {
        StepKind::GaussNewton
    };
    let stay = Update {
        spec: *spec,
        kind,
        condition,
    };
    if !(l_max > 0.0 && l_max.is_finite() && g.iter().all(|x| x.is_finite())) {
        // No information in the sensitivities: stay.
        return stay;
    }
    if kind == StepKind::LevenbergMarquardt {
        let mu = damping * h.trace() / n as f64;
        for i in 0..n {
            h[(i, i)] += mu;
        }
    }
    // The box is taken on the undamped step, so that β then shortens a step that fits.
    let r = cfg.max_relative_step;
    let lo = DVector::from_fn(n, |i, _| {
        ((tuned[i].min - theta[i]) / (beta * scale[i]))
            .max(-r)
            .min(0.0)
    });
    let hi = DVector::from_fn(n, |i, _| {
        ((tuned[i].max - theta[i]) / (beta * scale[i]))
            .min(r)
            .max(0.0)
    });
    let step = box_minimum(&h, &g, &lo, &hi);
    let next = tuned.iter().enumerate().fold(*spec, |s, (i, t)| {
        let v = theta[i] + beta * scale[i] * step[i];
        t.param.with(s, v.clamp(t.min, t.max))
    });
    Update {
        spec: next,
        kind,
        condition,
    }
}

/// The minimiser of q(δ) = 2gᵀδ + δᵀHδ over lo ≤ δ ≤ hi, H positive semi-definite with a
/// positive diagonal: the free minimum if it lies inside, else projected coordinate
/// descent, which converges for a convex q over a box.
fn box_minimum(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    lo: &DVector<f64>,
    hi: &DVector<f64>,
) -> DVector<f64> {
    let n = g.len();
    let inside = |d: &DVector<f64>| (0..n).all(|i| d[i] >= lo[i] && d[i] <= hi[i]);
    if let Some(chol) = h.clone().cholesky() {
        let free = -chol.solve(g);
        if inside(&free) {
            return free;
        }
    }
    let mut d = DVector::zeros(n);
    for _ in 0..10_000 {
        let mut change: f64 = 0.0;
        for i in 0..n {
            if h[(i, i)] <= 0.0 {
                continue;
            }
            let rest = g[i] + h.row(i).dot(&d.transpose()) - h[(i, i)] * d[i];
            let v = (-rest / h[(i, i)]).clamp(lo[i], hi[i]);
            change = change.max((v - d[i]).abs());
            d[i] = v;
        }
        if change < 1e-12 {
            break;
        }
    }
    d
}

/// One row of the iteration table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Iteration {
    /// Iteration number, from 0.
    pub k: usize,
    /// The gains the experiment ran with.
    pub tried: PfvstaSpec,
    /// J = Σ e² over the window, m².
    pub cost: f64,
    /// Accepted or rejected.
    pub verdict: Verdict,
    /// The gains for the next experiment.
    pub next: PfvstaSpec,
    /// The kind of the step to `next`.
    pub kind: StepKind,
    /// β used for that step.
    pub beta: f64,
    /// Condition number of the scaled PᵀP.
    pub condition: f64,
}

#[derive(Debug, Clone)]
struct Best {
    spec: PfvstaSpec,
    cost: f64,
    e: Vec<f64>,
    columns: Vec<Vec<f64>>,
}

/// The self-tuning loop as a state machine: told what each experiment measured, it says
/// what to try next. The experiments (simulated, or on the machine) are the caller's.
#[derive(Debug, Clone)]
pub struct SelfTuner {
    cfg: TunerConfig,
    tuned: Vec<Tuned>,
    beta: f64,
    /// λ of the next step.
    damping: f64,
    best: Option<Best>,
    k: usize,
}

impl SelfTuner {
    /// A tuner of the parameters `tuned` that has seen nothing yet.
    pub fn new(cfg: TunerConfig, tuned: Vec<Tuned>) -> Self {
        Self {
            beta: cfg.beta,
            damping: 0.0,
            cfg,
            tuned,
            best: None,
            k: 0,
        }
    }

    /// The parameters it tunes.
    pub fn params(&self) -> Vec<PfvstaParam> {
        self.tuned.iter().map(|t| t.param).collect()
    }

    /// The best gains seen so far and their cost.
    pub fn best(&self) -> Option<(PfvstaSpec, f64)> {
        self.best.as_ref().map(|b| (b.spec, b.cost))
    }

    /// Takes the windowed error and sensitivities (in the order of [`Self::params`]) of the
    /// experiment run with `tried` and returns the iteration row; its `next` is the gains
    /// for the next experiment.
    pub fn observe(&mut self, tried: PfvstaSpec, e: &[f64], columns: Vec<Vec<f64>>) -> Iteration {
        let cost: f64 = e.iter().map(|x| x * x).sum();
        let improved = self.best.as_ref().is_none_or(|b| cost < b.cost);
        let verdict = if improved {
            self.beta = self.cfg.beta;
            // Back towards Gauss-Newton; below 1e-3 λ it is Gauss-Newton.
            self.damping = if self.damping > 1e-3 * self.cfg.lm_damping {
                self.damping / 10.0
            } else {
                0.0
            };
            self.best = Some(Best {
                spec: tried,
                cost,
                e: e.to_vec(),
                columns,
            });
            Verdict::Accepted
        } else {
            self.beta *= 0.5;
            self.damping = (10.0 * self.damping).max(self.cfg.lm_damping);
            Verdict::Rejected
        };
        let best = self.best.as_ref().expect("set above");
        let up = update(
            &best.spec,
            &self.tuned,
            &best.e,
            &best.columns,
            self.beta,
            self.damping,
            &self.cfg,
        );
        let row = Iteration {
            k: self.k,
            tried,
            cost,
            verdict,
            next: up.spec,
            kind: up.kind,
            beta: self.beta,
            condition: up.condition,
        };
        self.k += 1;
        row
    }
}

/// The scan the tuner runs at `period_s`: the step on, the noise level of
/// `examples/pfvsta_scan.rs` (σ = 10 nm) and a noise seed (7) none of the checks uses (they
/// use 2, the seed of `pfvsta_scan`), so no gain is tuned to the noise sample it is judged on.
pub fn tuning_scan(period_s: f64) -> ScanExperiment {
    ScanExperiment {
        period_s,
        noise_std_m: 1e-8,
        noise_seed: 7,
        step_disturbance: true,
    }
}

/// The tuning experiment: the seed-002 scan under `scan`'s conditions, the cost over its
/// moving phases and the sensitivities on the nominal plant.
#[derive(Debug, Clone)]
pub struct ScanTuning {
    model: Seed002,
    scan: ScanExperiment,
    nominal_plant: FixedSs<2>,
}

/// One experiment as the tuner sees it.
#[derive(Debug, Clone)]
pub struct Measured {
    /// The run.
    pub run: ScanRun,
    /// r − y_measured over the window, m.
    pub e_m: Vec<f64>,
    /// ∂e/∂θ over the window, one column per parameter asked for.
    pub columns: Vec<Vec<f64>>,
}

impl Measured {
    /// J = Σ e² over the window, m².
    pub fn cost(&self) -> f64 {
        self.e_m.iter().map(|x| x * x).sum()
    }
}

/// A finished tuning.
#[derive(Debug, Clone, Serialize)]
pub struct Tuning {
    /// Every experiment.
    pub iterations: Vec<Iteration>,
    /// The best gains.
    pub best: PfvstaSpec,
    /// Their cost, m².
    pub best_cost: f64,
}

impl ScanTuning {
    /// The scan of `model` under `scan`; the sensitivities use the model's nominal plant.
    pub fn new(model: &Seed002, scan: ScanExperiment) -> Result<Self, TuningError> {
        Ok(Self {
            nominal_plant: nominal_plant(model, scan.period_s)?,
            model: model.clone(),
            scan,
        })
    }

    /// The run conditions.
    pub fn scan(&self) -> &ScanExperiment {
        &self.scan
    }

    /// Runs PFVSTA with `spec` through the scan: the law itself, as the loop runs it.
    pub fn run(&self, spec: &PfvstaSpec) -> Result<ScanRun, TuningError> {
        let mut law = LawSpec::Pfvsta(*spec).build(self.scan.period_s, None)?;
        Ok(self.scan.run(&self.model, &mut law)?)
    }

    /// Whether sample `k` of `run` is in the cost window (a moving phase: A/D or scan).
    fn in_window(run: &ScanRun, k: usize) -> bool {
        run.profile.phase(run.trace.t_s[k]) != ScanPhase::Idle
    }

    /// J of `run`, m².
    pub fn cost(run: &ScanRun) -> f64 {
        (0..run.trace.e_m.len())
            .filter(|&k| Self::in_window(run, k))
            .map(|k| run.trace.e_m[k].powi(2))
            .sum()
    }

    /// Runs `spec` and computes the sensitivities to `params` from the run's trace.
    pub fn measure(
        &self,
        spec: &PfvstaSpec,
        params: &[PfvstaParam],
        smoothing: Smoothing,
    ) -> Result<Measured, TuningError> {
        let run = self.run(spec)?;
        let window: Vec<usize> = (0..run.trace.e_m.len())
            .filter(|&k| Self::in_window(&run, k))
            .collect();
        let (e_m, columns) = windowed(
            Signals::from(&run.trace),
            &window,
            spec,
            self.scan.period_s,
            &self.nominal_plant,
            params,
            smoothing,
        )?;
        Ok(Measured { run, e_m, columns })
    }

    /// `iterations` simulated experiments of the self-tuning loop from `start` ([`tune`]).
    pub fn tune(
        &self,
        start: PfvstaSpec,
        tuned: &[Tuned],
        cfg: &TunerConfig,
        iterations: usize,
        on_iteration: impl FnMut(&Iteration),
    ) -> Result<Tuning, TuningError> {
        tune(
            start,
            tuned,
            cfg,
            iterations,
            |spec, params| {
                self.measure(spec, params, cfg.smoothing)
                    .map(|m| (m.e_m, m.columns))
            },
            on_iteration,
        )
    }

    /// θ ∂J/∂θ for every parameter at `spec`: from the sensitivities (None for ξ) and by
    /// central differences of the simulation with steps of `relative_step` of θ.
    pub fn cost_sensitivities(
        &self,
        spec: &PfvstaSpec,
        smoothing: Smoothing,
        relative_step: f64,
    ) -> Result<Vec<CostSensitivity>, TuningError> {
        let analytic: Vec<PfvstaParam> = PfvstaParam::ALL
            .into_iter()
            .filter(|&p| p != PfvstaParam::Xi)
            .collect();
        let m = self.measure(spec, &analytic, smoothing)?;
        PfvstaParam::ALL
            .into_iter()
            .map(|param| {
                let theta = param.get(spec);
                let from_tangent = analytic.iter().position(|&p| p == param).map(|i| {
                    let dj: f64 = 2.0
                        * m.e_m
                            .iter()
                            .zip(&m.columns[i])
                            .map(|(e, d)| e * d)
                            .sum::<f64>();
                    theta * dj
                });
                let h = theta * relative_step;
                let j = |v: f64| self.run(&param.with(*spec, v)).map(|r| Self::cost(&r));
                let fd = theta * (j(theta + h)? - j(theta - h)?) / (2.0 * h);
                Ok(CostSensitivity {
                    param,
                    value: theta,
                    cost: m.cost(),
                    from_tangent,
                    finite_difference: fd,
                })
            })
            .collect()
    }
}

/// Up to `iterations` experiments of the self-tuning loop from `start` (fewer if the update
/// proposes the gains just tried), each measured by `measure`
/// (in simulation or on the machine: the windowed error and its sensitivities to the
/// parameters asked, as [`windowed`] gives them); `on_iteration` sees each row as it is made
/// (a progress bar).
pub fn tune<E>(
    start: PfvstaSpec,
    tuned: &[Tuned],
    cfg: &TunerConfig,
    iterations: usize,
    mut measure: impl FnMut(&PfvstaSpec, &[PfvstaParam]) -> Result<(Vec<f64>, Vec<Vec<f64>>), E>,
    mut on_iteration: impl FnMut(&Iteration),
) -> Result<Tuning, E> {
    let mut tuner = SelfTuner::new(*cfg, tuned.to_vec());
    let params = tuner.params();
    let mut spec = start;
    let mut rows = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let (e, columns) = measure(&spec, &params)?;
        let row = tuner.observe(spec, &e, columns);
        let converged = row.next == spec;
        spec = row.next;
        on_iteration(&row);
        rows.push(row);
        // Nothing is left to learn; and so a trial followed by one of the same gains is a
        // live tuner's repeat of a disturbed run, which is how offline tells them.
        if converged {
            break;
        }
    }
    let (best, best_cost) = tuner.best().unwrap_or((start, f64::INFINITY));
    Ok(Tuning {
        iterations: rows,
        best,
        best_cost,
    })
}

/// The plant the sensitivities run through: `model`'s nominal one, at `period_s`.
pub fn nominal_plant(model: &Seed002, period_s: f64) -> Result<FixedSs<2>, TuningError> {
    let nominal = Seed002 {
        plant: model.nominal,
        ..model.clone()
    };
    Ok(nominal.plant_fixed(period_s)?)
}

/// What one experiment gives the tuner, simulated or on the machine: the error r − y over
/// the samples `window` of a run (indices into `signals`) and its sensitivities to
/// `params` there, for PFVSTA `spec` at `period_s` through `plant`.
pub fn windowed(
    signals: Signals<'_>,
    window: &[usize],
    spec: &PfvstaSpec,
    period_s: f64,
    plant: &FixedSs<2>,
    params: &[PfvstaParam],
    smoothing: Smoothing,
) -> Result<(Vec<f64>, Vec<Vec<f64>>), TuningError> {
    let full = sensitivities(signals, spec, period_s, plant, params, smoothing)?;
    let pick = |v: &[f64]| window.iter().map(|&k| v[k]).collect::<Vec<f64>>();
    Ok((
        pick(signals.error_m),
        full.iter().map(|c| pick(c)).collect(),
    ))
}

/// How J moves with one parameter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CostSensitivity {
    /// The parameter.
    pub param: PfvstaParam,
    /// Its value θ.
    pub value: f64,
    /// J at θ, m².
    pub cost: f64,
    /// θ ∂J/∂θ from the forward sensitivities, m² (None for ξ).
    pub from_tangent: Option<f64>,
    /// θ ∂J/∂θ by central differences of the simulation, m².
    pub finite_difference: f64,
}

/// The parameters the tuner moves from `start`, and their bounds. Chosen from |θ ∂J/∂θ|/J
/// at the printed gains (tangent; `examples/pfvsta_tune.rs`, 10 kHz / 5 kHz): a 4.4 / 14,
/// k1 0.48 / 1.6, h1.base 0.51 / 1.6; k2 below 1e-6 (it weighs e|e| with e in m) and the
/// slopes in |r̈| below 1e-4 (|r̈| ≠ 0 only in the A/D phases, outside the window): not
/// tuned. ξ moves J as much as k1 (1.4 / 18 by finite differences) but sets the fractional
/// operator's weights, which cannot change live: not tuned. h2.base (8e-4 / 5e-3) is tuned
/// all the same: it is the integral gain that rejects the step, and it moves once k1 and
/// a have (20 → 12 at 5 kHz). The gains stay within a factor 100 of their start; at
/// 10 kHz the tuner presses k1 against that bound (with 1e4, k1 reaches 1.6e4 in 50
/// experiments for 4 % more scan RMS; at 5 kHz it stops inside, at 4.5e3). a stays in
/// [0.2, 1] (the law takes (0, 1]); J rises steeply towards both ends (×1e6 at a = 0.25 at
/// 5 kHz), so the accept test turns such steps back.
pub fn tuned_params(start: &PfvstaSpec) -> Vec<Tuned> {
    [
        (PfvstaParam::K1, 1.0, 0.0, 100.0 * start.k1.max(1.0)),
        (PfvstaParam::A, 0.1, 0.2, 1.0),
        (
            PfvstaParam::H1Base,
            1.0,
            0.0,
            100.0 * start.h1.base.max(1.0),
        ),
        (
            PfvstaParam::H2Base,
            1.0,
            0.0,
            100.0 * start.h2.base.max(1.0),
        ),
    ]
    .into_iter()
    .map(|(param, scale_floor, min, max)| Tuned {
        param,
        min,
        max,
        scale_floor,
    })
    .collect()
}
