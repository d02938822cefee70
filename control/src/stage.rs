//! The plant side of the loop: a plant model with its disturbances, measurement noise and
//! actuator delay, sampled once per period. The in-process simulator and the plant-emulator
//! process both run this, so a lockstep run across processes repeats the simulation bit for bit.

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::lti::FixedSs;
use crate::noise::GaussianNoise;

/// A plant: force in, position out, strictly proper (the output of sample k does not depend
/// on the force of sample k).
pub trait Plant {
    /// Position now, m.
    fn position_m(&self) -> f64;
    /// Applies `force_n` for one period.
    fn advance(&mut self, force_n: f64);
    /// Back to rest at the origin.
    fn reset(&mut self);
}

/// A linear plant of order `N` and its state.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearPlant<const N: usize> {
    sys: FixedSs<N>,
    x: SVector<f64, N>,
}

impl<const N: usize> LinearPlant<N> {
    /// The plant at rest.
    pub fn new(sys: FixedSs<N>) -> Self {
        Self {
            sys,
            x: SVector::zeros(),
        }
    }
}

impl<const N: usize> Plant for LinearPlant<N> {
    fn position_m(&self) -> f64 {
        self.sys.output(&self.x, 0.0)
    }

    fn advance(&mut self, force_n: f64) {
        self.sys.advance(&mut self.x, force_n);
    }

    fn reset(&mut self) {
        self.x = SVector::zeros();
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
        let n = self.config.extra_delay;
        // delay_line[0] is the newest command; the plant gets the one n samples old.
        self.delay_line.copy_within(0..n, 1);
        self.delay_line[0] = command_n;
        let force = self.delay_line[n] + self.config.disturbance.force_n.at(t_s);
        self.plant.advance(force);
        self.k += 1;
    }

    /// Holds the plant for the current period (a brake takes every force; the command delay
    /// line still shifts, with zero) and moves to the next one.
    pub fn hold(&mut self) {
        let n = self.config.extra_delay;
        self.delay_line.copy_within(0..n, 1);
        self.delay_line[0] = 0.0;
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
