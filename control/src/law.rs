//! The interface every control law implements: the same object runs in the daemon's
//! real-time loop, in the in-process simulator and in tests.

use serde::{Deserialize, Serialize};

/// The reference for one sample: position and its derivatives, SI units.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    /// r, m.
    pub position_m: f64,
    /// dr/dt, m/s.
    pub velocity_mps: f64,
    /// d²r/dt², m/s².
    pub accel_mps2: f64,
}

impl Setpoint {
    /// Standing still at `position_m`.
    pub fn hold(position_m: f64) -> Self {
        Self {
            position_m,
            ..Self::default()
        }
    }
}

/// What a law computed for one sample, split into its parts for the trace.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LawOutput {
    /// e = r − y_measured, m.
    pub error_m: f64,
    /// The law's sliding variable (σ for ISMC, s for the super-twisting family).
    pub sliding: f64,
    /// Feedforward force, N.
    pub u_ff_n: f64,
    /// Linear feedback force, N.
    pub u_fb_n: f64,
    /// Switching (nonlinear) force, N.
    pub u_sw_n: f64,
    /// The command, u_ff + u_fb + u_sw, N.
    pub u_n: f64,
}

/// A discrete-time control law: one call per sample, no allocation, no I/O.
pub trait Law {
    /// Computes the command for this sample from the setpoint and the measured position.
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput;

    /// Returns every state to its initial value; parameters and gains are kept.
    fn reset(&mut self);
}

impl<L: Law + ?Sized> Law for Box<L> {
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        (**self).step(setpoint, measured_m)
    }

    fn reset(&mut self) {
        (**self).reset()
    }
}
