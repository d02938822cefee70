//! The wafer-exchange experiment of seed 000 (Figs. 5 and 6), as this project chose it.
//!
//! The paper does not give the move, the disturbance or where t = 0 lies; our choices:
//! - the move: 0.2 m, jerk-limited, 1 m/s, 10 m/s², 1000 m/s³ (0.31 s: 0.11 s accelerating
//!   and braking each, 0.09 s at 1 m/s; peak feedforward force m·a ≈ 1.4 kN), a long-stroke
//!   exchange move of a wafer stage;
//! - t = 0 at the end of the setpoint move; the performance window of eq. (23) is
//!   t ∈ [0, 0.15] s, the settling after the move, as Fig. 6 reads;
//! - f_d = −20 N, constant, against the direction of travel (a cable-slab or friction-like
//!   force). Fig. 5 shows κ must pass ≈ 25 to reject the static disturbance, which by (16)
//!   means |f_d| just below that;
//! - 1 nm (1σ) white measurement noise, seed 5000;
//! - 0.5 s at rest before the move so that every integrator has settled on f_d.

use crate::law::{Law, Setpoint};
use crate::models::{ModelError, StageModelFile};
use crate::profile::{JerkLimitedMove, MoveLimits, Scheduled};
use crate::sim::{Trace, simulate, simulate_delayed};
use crate::stage::{Disturbance, LinearPlant, Plant, Stage, StageConfig, Step};

/// The experiment's parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WaferExchange {
    /// Move length, m.
    pub distance_m: f64,
    /// Move limits.
    pub limits: MoveLimits,
    /// Constant input disturbance f_d, N.
    pub force_disturbance_n: f64,
    /// Measurement noise, m (1σ).
    pub noise_std_m: f64,
    /// Noise seed.
    pub noise_seed: u64,
    /// Rest before the move starts, s.
    pub pre_roll_s: f64,
    /// Length of the performance window after the move, s.
    pub window_s: f64,
}

impl Default for WaferExchange {
    fn default() -> Self {
        Self {
            distance_m: 0.2,
            limits: MoveLimits {
                velocity_mps: 1.0,
                accel_mps2: 10.0,
                jerk_mps3: 1000.0,
            },
            force_disturbance_n: -20.0,
            noise_std_m: 1e-9,
            noise_seed: 5000,
            pre_roll_s: 0.5,
            window_s: 0.15,
        }
    }
}

/// A run of the experiment, with the indices of its performance window.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// Every signal.
    pub trace: Trace,
    /// First sample of the window (t = 0, the end of the move).
    pub window_start: usize,
    /// One past the last sample of the window.
    pub window_end: usize,
}

impl Run {
    /// The error over the window.
    pub fn window_error(&self) -> &[f64] {
        &self.trace.e_m[self.window_start..self.window_end]
    }

    /// J = Σ e² over the window (eq. 23 as a sum), m².
    pub fn cost(&self) -> f64 {
        self.window_error().iter().map(|e| e * e).sum()
    }

    /// Largest excursion past the target in the direction of travel, m (0 if none).
    pub fn overshoot_m(&self) -> f64 {
        // Travelling in +r, the stage is past the target when y > r, i.e. e < 0.
        self.window_error().iter().map(|e| -e).fold(0.0, f64::max)
    }

    /// The error at the end of the window, m.
    pub fn final_error_m(&self) -> f64 {
        *self.window_error().last().expect("non-empty window")
    }
}

impl WaferExchange {
    /// The setpoint schedule on a loop of sample time `period_s`.
    pub fn schedule(&self, period_s: f64) -> Scheduled<JerkLimitedMove> {
        let profile = JerkLimitedMove::new(0.0, self.distance_m, self.limits)
            .expect("the experiment's limits are valid");
        Scheduled {
            profile,
            start_k: (self.pre_roll_s / period_s).round() as u64,
            period_s,
        }
    }

    /// The plant side: the model's plant with the experiment's disturbance and noise; sample 0
    /// is at t = −(pre-roll + move) so that t = 0 is the end of the move.
    pub fn stage(&self, model: &StageModelFile) -> Stage<LinearPlant<8>> {
        self.stage_of(
            model,
            LinearPlant::new(model.plant_fixed().expect("8th-order plant")),
        )
    }

    fn stage_of<P: Plant>(&self, model: &StageModelFile, plant: P) -> Stage<P> {
        let t = model.period_s();
        let config = StageConfig {
            disturbance: Disturbance {
                force_n: Step::constant(self.force_disturbance_n),
                output_m: Step::default(),
            },
            noise_std_m: self.noise_std_m,
            noise_seed: self.noise_seed,
            extra_delay: 0,
            t0_s: -(self.schedule(t).end_k() as f64) * t,
        };
        Stage::new(plant, t, config)
    }

    /// Runs `law` through the experiment on `model`.
    pub fn run<L: Law + ?Sized>(&self, model: &StageModelFile, law: &mut L) -> Run {
        let mut stage = self.stage(model);
        self.run_with(model, |sched, n| {
            simulate(&mut stage, law, |k| sched.at(k), n)
        })
    }

    /// [`Self::run`] with every command reaching the stage `command_delay_s` after its sample
    /// (the delayed zero-order hold of the model's continuous-time equivalent).
    pub fn run_delayed<L: Law + ?Sized>(
        &self,
        model: &StageModelFile,
        law: &mut L,
        command_delay_s: f64,
    ) -> Result<Run, ModelError> {
        let mut stage = self.stage_of(model, model.delayed_plant()?);
        Ok(self.run_with(model, |sched, n| {
            simulate_delayed(&mut stage, law, |k| sched.at(k), n, command_delay_s)
        }))
    }

    fn run_with(
        &self,
        model: &StageModelFile,
        simulate: impl FnOnce(&Scheduled<JerkLimitedMove>, usize) -> Trace,
    ) -> Run {
        let t = model.period_s();
        let sched = self.schedule(t);
        let end = sched.end_k() as usize;
        let n = end + self.window_samples(t);
        Run {
            trace: simulate(&sched, n),
            window_start: end,
            window_end: n,
        }
    }

    /// Samples in the performance window [0, window_s], both ends included.
    pub fn window_samples(&self, period_s: f64) -> usize {
        (self.window_s / period_s).round() as usize + 1
    }

    /// The setpoint of sample k (for callers that drive the loop themselves).
    pub fn setpoint(&self, period_s: f64, k: u64) -> Setpoint {
        self.schedule(period_s).at(k)
    }
}
