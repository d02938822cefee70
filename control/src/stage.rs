//! The plant side of the loop: a plant model with its disturbances, measurement noise and
//! actuator delay, sampled once per period. The in-process simulator and the plant-emulator
//! process both run this, so a lockstep run across processes repeats the simulation bit for bit.
//! A command may also arrive inside its period, as on a real-time host
//! ([`Stage::apply_delayed`]), and the stage can be braked ([`Stage::hold`]).

use nalgebra::{DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::lti::{ContinuousSs, DelayedZoh, FixedSs, LtiError};
use crate::noise::GaussianNoise;

/// A plant: force in, position out, strictly proper (the output of sample k does not depend
/// on the force of sample k).
pub trait Plant {
    /// Position now, m.
    fn position_m(&self) -> f64;
    /// Applies `force_n` for one period.
    fn advance(&mut self, force_n: f64);
    /// Stops the plant where it is: at rest (velocity zero, every internal mode settled) at
    /// the current position, so that with no force it stays there.
    fn brake(&mut self);
    /// Back to rest at the origin.
    fn reset(&mut self);
}

/// A plant that can take a force arriving inside the period.
pub trait DelayedInput: Plant {
    /// Applies `previous_force_n` for the first `delay_fraction` of the period (a fraction
    /// in [0, 1]) and `force_n` for the rest of it.
    fn advance_delayed(&mut self, previous_force_n: f64, force_n: f64, delay_fraction: f64);
}

/// A linear plant of order `N` and its state.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearPlant<const N: usize> {
    sys: FixedSs<N>,
    x: SVector<f64, N>,
    rest: RestStates<N>,
}

impl<const N: usize> LinearPlant<N> {
    /// The plant at rest.
    pub fn new(sys: FixedSs<N>) -> Self {
        Self {
            rest: RestStates::new(&sys),
            sys,
            x: SVector::zeros(),
        }
    }

    /// The state now.
    pub fn state(&self) -> &SVector<f64, N> {
        &self.x
    }
}

impl<const N: usize> Plant for LinearPlant<N> {
    fn position_m(&self) -> f64 {
        self.sys.output(&self.x, 0.0)
    }

    fn advance(&mut self, force_n: f64) {
        self.sys.advance(&mut self.x, force_n);
    }

    fn brake(&mut self) {
        let y = self.position_m();
        self.x = self.rest.at(&self.x, y);
    }

    fn reset(&mut self) {
        self.x = SVector::zeros();
    }
}

/// The states a plant can rest in without force, x = A x (the kernel of A − I: the rigid-body
/// position of a stage), and how to pick the one at a given position. Computed once.
#[derive(Debug, Clone, PartialEq)]
struct RestStates<const N: usize> {
    /// A basis V of the kernel in its first `dim` columns (zero after).
    basis: SMatrix<f64, N, N>,
    /// Coefficients of the rest state from x: c = G x + h y (see [`RestStates::new`]).
    from_x: SMatrix<f64, N, N>,
    from_y: SVector<f64, N>,
}

impl<const N: usize> RestStates<N> {
    /// The kernel of A − I by SVD, each basis vector refined by iterative refinement so that
    /// its small components are accurate to their own size (in the wafer stage's realisation
    /// the position lives in components 1e-11 of the largest; an SVD alone gets them to 1e-16
    /// absolute, which would leave the braked stage drifting). The rest state at position y
    /// nearest to x: the projection of x onto the kernel, moved along it until C x = y.
    fn new(sys: &FixedSs<N>) -> Self {
        let none = Self {
            basis: SMatrix::zeros(),
            from_x: SMatrix::zeros(),
            from_y: SVector::zeros(),
        };
        let k = DMatrix::from_fn(N, N, |i, j| sys.a[(i, j)] - if i == j { 1.0 } else { 0.0 });
        let Some(svd) = nalgebra::SVD::try_new(k.clone(), true, true, f64::EPSILON, 0) else {
            return none;
        };
        let tol = 1e-10 * svd.singular_values.max();
        let Some(v_t) = svd.v_t.clone() else {
            return none;
        };
        let null: Vec<usize> = (0..N).filter(|&i| svd.singular_values[i] <= tol).collect();
        let Ok(pinv) = svd.pseudo_inverse(tol) else {
            return none;
        };
        if null.is_empty() {
            return none;
        }
        let mut v = DMatrix::from_fn(N, null.len(), |i, j| v_t[(null[j], i)]);
        for _ in 0..3 {
            v -= &pinv * (&k * &v);
        }
        let r = null.len();
        let Some(m) = (v.transpose() * &v).try_inverse() else {
            return none;
        };
        let c = DMatrix::from_fn(1, N, |_, j| sys.c[j]);
        let c_v = &c * &v;
        let q = (&c_v * &m * c_v.transpose())[(0, 0)];
        let project = &m * v.transpose();
        let (from_x, from_y) = if q != 0.0 && q.is_finite() {
            let h = &m * c_v.transpose() / q;
            ((DMatrix::identity(r, r) - &h * &c_v) * &project, h)
        } else {
            (project, DMatrix::zeros(r, 1))
        };
        Self {
            basis: SMatrix::from_fn(|i, j| if j < r { v[(i, j)] } else { 0.0 }),
            from_x: SMatrix::from_fn(|i, j| if i < r { from_x[(i, j)] } else { 0.0 }),
            from_y: SVector::from_fn(|i, _| if i < r { from_y[(i, 0)] } else { 0.0 }),
        }
    }

    /// The rest state at position `y_m` nearest to `x` (the origin for a plant that has no
    /// rest state but it).
    fn at(&self, x: &SVector<f64, N>, y_m: f64) -> SVector<f64, N> {
        self.basis * (self.from_x * x + self.from_y * y_m)
    }
}

/// A linear plant that also knows how it moves between samples, so that it can take a
/// command arriving inside the period ([`DelayedZoh`]).
#[derive(Debug, Clone, PartialEq)]
pub struct DelayedInputPlant<const N: usize> {
    plant: LinearPlant<N>,
    hold: DelayedZoh<N>,
}

impl<const N: usize> DelayedInputPlant<N> {
    /// From a sampled model alone (its continuous-time equivalent by `d2c`); fails if the
    /// model has none.
    pub fn new(sys: FixedSs<N>) -> Result<Self, LtiError> {
        Ok(Self {
            hold: DelayedZoh::from_discrete(&sys)?,
            plant: LinearPlant::new(sys),
        })
    }

    /// From the continuous-time stage, sampled at `period_s` (exact ZOH).
    pub fn from_continuous(sys: &ContinuousSs, period_s: f64) -> Result<Self, LtiError> {
        let sampled = FixedSs::try_from(&sys.zoh(period_s)?)?;
        Ok(Self {
            hold: DelayedZoh::from_continuous(sys, period_s)?,
            plant: LinearPlant::new(sampled),
        })
    }

    /// The plant as sampled.
    pub fn sampled(&self) -> &LinearPlant<N> {
        &self.plant
    }

    /// Its Γ0(d), Γ1(d).
    pub fn delayed_zoh(&self) -> &DelayedZoh<N> {
        &self.hold
    }
}

impl<const N: usize> Plant for DelayedInputPlant<N> {
    fn position_m(&self) -> f64 {
        self.plant.position_m()
    }

    fn advance(&mut self, force_n: f64) {
        self.plant.advance(force_n);
    }

    fn brake(&mut self) {
        self.plant.brake();
    }

    fn reset(&mut self) {
        self.plant.reset();
    }
}

impl<const N: usize> DelayedInput for DelayedInputPlant<N> {
    fn advance_delayed(&mut self, previous_force_n: f64, force_n: f64, delay_fraction: f64) {
        let p = &mut self.plant;
        self.hold.advance(
            &p.sys.a,
            &mut p.x,
            previous_force_n,
            force_n,
            delay_fraction,
        );
    }
}
/// A signal that is 0 before `at_s` and `value` from then on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Step {
    /// Switch-on time, s (use a large negative time for "always on").
    pub at_s: f64,
    /// Value after the switch.
    pub value: f64,
}

impl Step {
    /// Always on.
    pub fn constant(value: f64) -> Self {
        Self {
            at_s: f64::NEG_INFINITY,
            value,
        }
    }

    /// The value at `t_s`.
    pub fn at(&self, t_s: f64) -> f64 {
        if t_s >= self.at_s { self.value } else { 0.0 }
    }
}

/// Disturbances of Fig. 3: an input force f_d and an output (measurement) offset d.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Disturbance {
    /// f_d, N, added to the actuator force.
    pub force_n: Step,
    /// d, m, added to the measured position.
    pub output_m: Step,
}

/// Everything about the plant side apart from the plant itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StageConfig {
    /// Disturbances.
    pub disturbance: Disturbance,
    /// Standard deviation of the white measurement noise, m.
    pub noise_std_m: f64,
    /// Seed of the noise.
    pub noise_seed: u64,
    /// Extra samples between a command and the plant input (computation delay beyond the
    /// one sample every sampled loop has).
    pub extra_delay: usize,
    /// Time of sample 0, s.
    pub t0_s: f64,
}

/// Longest extra actuator delay, samples.
pub const MAX_EXTRA_DELAY: usize = 15;

/// A plant with its disturbances, noise and delay: the plant side of one sample loop.
#[derive(Debug, Clone)]
pub struct Stage<P> {
    plant: P,
    config: StageConfig,
    period_s: f64,
    noise: GaussianNoise,
    delay_line: [f64; MAX_EXTRA_DELAY + 1],
    k: u64,
}

/// One measurement of the plant side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Sample number.
    pub k: u64,
    /// Time of the sample, s.
    pub t_s: f64,
    /// True position y, m.
    pub position_m: f64,
    /// What the sensor reports: y + d + noise, m.
    pub measured_m: f64,
}

impl<P: Plant> Stage<P> {
    /// A stage at sample 0. The extra delay is capped at [`MAX_EXTRA_DELAY`].
    pub fn new(plant: P, period_s: f64, config: StageConfig) -> Self {
        let config = StageConfig {
            extra_delay: config.extra_delay.min(MAX_EXTRA_DELAY),
            ..config
        };
        Self {
            plant,
            period_s,
            noise: GaussianNoise::new(config.noise_std_m, config.noise_seed),
            config,
            delay_line: [0.0; MAX_EXTRA_DELAY + 1],
            k: 0,
        }
    }

    /// The sample of the current period.
    pub fn measure(&mut self) -> Measurement {
        let t_s = self.t_s();
        let y = self.plant.position_m();
        let measured_m = y + self.config.disturbance.output_m.at(t_s) + self.noise.sample();
        Measurement {
            k: self.k,
            t_s,
            position_m: y,
            measured_m,
        }
    }

    /// Applies the command of the current period and moves to the next one.
    pub fn apply(&mut self, command_n: f64) {
        let t_s = self.t_s();
        let force = self.shift_in(command_n) + self.config.disturbance.force_n.at(t_s);
        self.plant.advance(force);
        self.k += 1;
    }

    /// Puts `command_n` into the delay line; returns the command the plant gets now.
    fn shift_in(&mut self, command_n: f64) -> f64 {
        let n = self.config.extra_delay;
        // delay_line[0] is the newest command; the plant gets the one n samples old.
        self.delay_line.copy_within(0..n, 1);
        self.delay_line[0] = command_n;
        self.delay_line[n]
    }

    /// The brake, for the current period, then the next one: the plant is stopped at its
    /// current position (velocity zero, every mode at rest: [`Plant::brake`]) and the
    /// command delay line is emptied, since the brake takes every force.
    ///
    /// On release (the next [`Self::apply`]) the stage starts at rest at the held position
    /// with the force the loop commands, and nothing of the move before the brake: no
    /// velocity, no force still in the delay line, no lurch.
    pub fn hold(&mut self) {
        self.plant.brake();
        self.delay_line = [0.0; MAX_EXTRA_DELAY + 1];
        self.k += 1;
    }

    /// Time of the current sample, s.
    pub fn t_s(&self) -> f64 {
        self.config.t0_s + self.k as f64 * self.period_s
    }

    /// The plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }
}

impl<P: DelayedInput> Stage<P> {
    /// Applies the command of the current period as a real stage feels it when the command
    /// arrives `delay_s` after the sample: the force in effect stays until then, the new one
    /// from then to the next sample ([`DelayedZoh`]); then moves to the next period.
    ///
    /// The disturbance, noise and extra delay line are those of [`Self::apply`] (with an
    /// extra delay, the plant's input switches at t_k + d from the command n + 1 samples old
    /// to the one n samples old). `delay_s` ≤ 0 (or NaN) is [`Self::apply`] itself, bit for
    /// bit; `delay_s` ≥ the period holds the previous force for the whole period (the command
    /// takes effect from the next sample, as [`Self::apply`] with one more sample of delay).
    pub fn apply_delayed(&mut self, command_n: f64, delay_s: f64) {
        if delay_s.is_nan() || delay_s <= 0.0 {
            self.apply(command_n);
            return;
        }
        let t_s = self.t_s();
        let force_d = self.config.disturbance.force_n.at(t_s);
        let previous = self.delay_line[self.config.extra_delay];
        let now = self.shift_in(command_n);
        self.plant.advance_delayed(
            previous + force_d,
            now + force_d,
            (delay_s / self.period_s).min(1.0),
        );
        self.k += 1;
    }
}
