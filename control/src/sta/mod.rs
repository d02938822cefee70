//! The super-twisting family of seed 002 (Kuang, Sun, Gao, Tomizuka): PFVSTA (eqs. 8-14)
//! and the baselines of Section 4 (CGSTA, LVGSTA, FCGSTA, IFVSTA), one law with three
//! choices — the surface, the switching function, the feedforward — plus VGPID.
//!
//! u = u_eq + u_sw (9), for the plant v̇ = −T_v v + K u + d (4) with nominal K̄, T̄v:
//! - u_eq = (r̈ − k1 d/dt D^{ξ−1}[sig(e)^a] − (k2/a)|e|^{1/a−1} ė + T̄v v)/K̄ (14);
//! - u_sw = −h1 Φ1(s)/K̄ − ∫ h2 Φ2(s)/K̄ dt (10).
//!
//! Conventions and discrete forms (the paper gives none):
//! - e = p − r as in the paper (the trace's `error_m` keeps the crate's r − y);
//! - ė and v are backward differences of e and of the measured position, so s, ė and e
//!   share one half-sample lag; at the first sample after a reset both are 0 (no kick);
//! - the integral of (10) is backward Euler, z(k) = z(k−1) + ΔT h2 Φ2(s(k))/K̄;
//! - h1, h2 are scheduled on the reference acceleration |r̈|, not the measured one: v̇
//!   from a twice-differenced noisy position has a noise of 2σ/ΔT² (2 m/s² for σ = 10 nm
//!   at 10 kHz, a fifth of the peak reference acceleration), and the uncertainty Remark 2
//!   compensates is the one the planned acceleration brings;
//! - units: u in V (the `*_n` fields of [`LawOutput`] carry volts for this family), e in
//!   m, s in m/s.

mod surface;
mod switching;
mod vgpid;

pub mod sensitivity;
pub mod tuning;

pub use surface::{Surface, SurfaceParams, SurfaceSample, sig};
pub use switching::{AccelGain, Switching, alpha};
pub use vgpid::{Vgpid, VgpidParams};

use serde::{Deserialize, Serialize};

use crate::ismc::GainsError;
use crate::law::{Law, LawOutput, Setpoint};

/// The nominal plant the laws are designed on: v̇ = −T̄v v + K̄ u.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NominalPlant {
    /// K̄, m/(s²·V).
    pub k: f64,
    /// T̄v, 1/s.
    pub tv: f64,
}

impl Default for NominalPlant {
    /// Seed 002: K̄ = 4, T̄v = 1.
    fn default() -> Self {
        Self { k: 4.0, tv: 1.0 }
    }
}

impl NominalPlant {
    pub(crate) fn check(&self) -> Result<(), GainsError> {
        if !(self.k.is_finite() && self.k > 0.0 && self.tv.is_finite()) {
            return Err(GainsError(format!(
                "nominal plant needs K > 0 and finite Tv, got {}, {}",
                self.k, self.tv
            )));
        }
        Ok(())
    }
}

pub(crate) fn check_period(period_s: f64) -> Result<(), GainsError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(GainsError(format!(
            "sample time must be positive, got {period_s}"
        )));
    }
    Ok(())
}

/// Everything a super-twisting law of the family is made of.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaParams {
    /// The model u_eq inverts.
    pub nominal: NominalPlant,
    /// The sliding surface (8) or a baseline's.
    pub surface: SurfaceParams,
    /// Φ1 and Φ2.
    pub switching: Switching,
    /// h1 of (10).
    pub h1: AccelGain,
    /// h2 of (10).
    pub h2: AccelGain,
    /// Whether u_eq carries the r̈/K̄ feedforward (PFVSTA) or not (IFVSTA).
    pub feedforward: bool,
    /// ΔT, s.
    pub period_s: f64,
}

/// A super-twisting law of seed 002. O(1) per sample, no allocation in `step` (the
/// fractional operator's buffers are sized at construction).
#[derive(Debug, Clone, PartialEq)]
pub struct SuperTwisting {
    params: StaParams,
    surface: Surface,
    /// ∫ h2 Φ2(s)/K̄ dt, V.
    integral_v: f64,
    e_prev_m: f64,
    y_prev_m: f64,
    primed: bool,
}

impl SuperTwisting {
    /// A law at rest.
    pub fn new(params: StaParams) -> Result<Self, GainsError> {
        params.nominal.check()?;
        check_period(params.period_s)?;
        check_switching(params.h1, params.h2, params.switching)?;
        let surface = Surface::new(params.surface, params.period_s)?;
        Ok(Self {
            params,
            surface,
            integral_v: 0.0,
            e_prev_m: 0.0,
            y_prev_m: 0.0,
            primed: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &StaParams {
        &self.params
    }

    /// The rule for a live change of the surface's k1, k2, a and of h1, h2, Φ1 (ξ is fixed:
    /// [`crate::law_params`]): the constructor's, and k1 > 0 only on a surface built with
    /// its fractional term (the operator is allocated at construction, not in the loop).
    pub(crate) fn check_live(
        &self,
        surface: SurfaceParams,
        h1: AccelGain,
        h2: AccelGain,
        switching: Switching,
    ) -> Result<(), GainsError> {
        surface.check()?;
        if surface.k1 > 0.0 && !self.surface.has_fractional_term() {
            return Err(GainsError(
                "k1 > 0 needs the fractional term, which this law was built without (k1 = 0): set k1 in the config and restart".into(),
            ));
        }
        check_switching(h1, h2, switching)
    }

    /// k1, k2, a, h1, h2 and Φ1 from the next step on, checked by [`Self::check_live`];
    /// every state is kept (the fractional operator's memory, the integral of u_sw, e and y
    /// before): see [`Surface::set_coefficients`] for what the surface does with them.
    pub(crate) fn set_live(
        &mut self,
        surface: SurfaceParams,
        h1: AccelGain,
        h2: AccelGain,
        switching: Switching,
    ) {
        self.surface
            .set_coefficients(surface.k1, surface.k2, surface.a);
        self.params.surface = surface;
        self.params.h1 = h1;
        self.params.h2 = h2;
        self.params.switching = switching;
    }
}

/// The rule for h1, h2 and h3, at construction and for a live change.
fn check_switching(h1: AccelGain, h2: AccelGain, switching: Switching) -> Result<(), GainsError> {
    if !(h1.is_valid() && h2.is_valid()) {
        return Err(GainsError("h1 and h2 must be finite and >= 0".into()));
    }
    if let Switching::Classic { h3 } = switching
        && !(h3.is_finite() && h3 >= 0.0)
    {
        return Err(GainsError(format!("h3 must be finite and >= 0, got {h3}")));
    }
    Ok(())
}

impl Law for SuperTwisting {
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        let p = &self.params;
        let e = measured_m - setpoint.position_m;
        if !self.primed {
            self.e_prev_m = e;
            self.y_prev_m = measured_m;
            self.primed = true;
        }
        let e_dot = (e - self.e_prev_m) / p.period_s;
        let v = (measured_m - self.y_prev_m) / p.period_s;
        self.e_prev_m = e;
        self.y_prev_m = measured_m;

        let sample = self.surface.step(e, e_dot);
        let k = p.nominal.k;
        let u_ff = if p.feedforward {
            setpoint.accel_mps2 / k
        } else {
            0.0
        };
        let u_fb = (p.nominal.tv * v - sample.fractional_rate - sample.power_rate) / k;

        let accel = setpoint.accel_mps2;
        let (phi1, phi2) = p.switching.phi(sample.s);
        self.integral_v += p.period_s * p.h2.at(accel) * phi2 / k;
        let u_sw = -p.h1.at(accel) * phi1 / k - self.integral_v;

        LawOutput {
            error_m: -e,
            sliding: sample.s,
            u_ff_n: u_ff,
            u_fb_n: u_fb,
            u_sw_n: u_sw,
            u_n: u_ff + u_fb + u_sw,
        }
    }

    fn reset(&mut self) {
        self.surface.reset();
        self.integral_v = 0.0;
        self.primed = false;
    }
}
