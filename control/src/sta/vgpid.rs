//! The variable-gain PID baseline of seed 002 (Section 4.A.3, after its ref. [15]): a PID
//! on e whose proportional gain is raised by ΔKp1 in the acceleration/deceleration phases
//! and by ΔKp2 elsewhere. The phase is read from the reference: |r̈| > 0 is A/D. Feedback
//! only — the paper gives VGPID no feedforward.
//!
//! Discrete forms: backward-Euler integral, backward-difference derivative (no filter), as
//! the super-twisting laws use, with the same no-kick start.

use serde::{Deserialize, Serialize};

use super::check_period;
use crate::ismc::GainsError;
use crate::law::{Law, LawOutput, Setpoint};

/// VGPID gains, error in m to command in V.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VgpidParams {
    /// Kp, V/m.
    pub kp: f64,
    /// Ki, V/(m·s).
    pub ki: f64,
    /// Kd, V·s/m.
    pub kd: f64,
    /// ΔKp1, added to Kp while the reference accelerates, V/m.
    pub dkp_ad: f64,
    /// ΔKp2, added to Kp otherwise, V/m.
    pub dkp_other: f64,
}

/// The VGPID law.
#[derive(Debug, Clone, PartialEq)]
pub struct Vgpid {
    params: VgpidParams,
    period_s: f64,
    integral: f64,
    e_prev_m: f64,
    primed: bool,
}

impl Vgpid {
    /// A law at rest.
    pub fn new(params: VgpidParams, period_s: f64) -> Result<Self, GainsError> {
        check_period(period_s)?;
        let VgpidParams {
            kp,
            ki,
            kd,
            dkp_ad,
            dkp_other,
        } = params;
        if [kp, ki, kd, dkp_ad, dkp_other]
            .iter()
            .any(|g| !g.is_finite())
        {
            return Err(GainsError("VGPID gains must be finite".into()));
        }
        Ok(Self {
            params,
            period_s,
            integral: 0.0,
            e_prev_m: 0.0,
            primed: false,
        })
    }

    /// The gains.
    pub fn params(&self) -> &VgpidParams {
        &self.params
    }
}

impl Law for Vgpid {
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        let p = &self.params;
        let e = setpoint.position_m - measured_m;
        if !self.primed {
            self.e_prev_m = e;
            self.primed = true;
        }
        let kp = p.kp
            + if setpoint.accel_mps2 != 0.0 {
                p.dkp_ad
            } else {
                p.dkp_other
            };
        self.integral += self.period_s * e;
        let e_dot = (e - self.e_prev_m) / self.period_s;
        self.e_prev_m = e;
        let u = kp * e + p.ki * self.integral + p.kd * e_dot;
        LawOutput {
            error_m: e,
            sliding: 0.0,
            u_ff_n: 0.0,
            u_fb_n: u,
            u_sw_n: 0.0,
            u_n: u,
        }
    }

    fn reset(&mut self) {
        self.integral = 0.0;
        self.primed = false;
    }
}
