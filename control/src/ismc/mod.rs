//! Integral sliding mode control of seed 000 (Fig. 3; eqs. 4-7, 12, 18-21).
//!
//! u = u_ff + u_fb + u_smc, with
//! - u_ff(k) = m · a(k − δ): the acceleration feedforward (18), delayed δ samples (19) to
//!   line up with the feedback forces;
//! - u_fb = C_fb e, e = r − y_measured (7, 20, 21); the measured position carries the output
//!   disturbance d, so this is e = r − y − d;
//! - σ = de/dt + γ ∫u_fb (6), γ = 1/m;
//! - u_smc = κ · sat(σ/ε) (4, 5).
//!
//! Discrete forms (the paper gives none), chosen so that the saturated part acts as an
//! integrator with the sign of the plant: a positive error pushes u up, and inside the
//! boundary layer dσ/dt = −(κ/m)σ − f_d/m as in (13).
//! - ∫u_fb: backward Euler, I(k) = I(k−1) + ΔT · u_fb(k). C_fb is strictly proper, so u_fb(k)
//!   is known before e(k) is used.
//! - de/dt: selectable ([`Derivative`]): the backward difference or the second-order
//!   backward difference (BDF2, the default of [`crate::any_law::IsmcSpec`] because it admits
//!   a larger κ/ε inside the boundary layer, see [`crate::ismc::stability`]). At the first
//!   sample after a reset the previous errors are taken equal to the current one, so enabling
//!   the law with an error does not kick.
//!
//! Modes: PD (the switching part off, κ = 0 in effect), PID (the linear branch κσ/ε
//! everywhere, no saturation) and SMC (the saturation of (5)).

pub mod gradient;
pub mod self_tuning;
pub mod stability;
pub mod wafer_exchange;

use nalgebra::SVector;
use serde::{Deserialize, Serialize};

use crate::law::{Law, LawOutput, Setpoint};
use crate::lti::FixedSs;

/// Longest feedforward delay the law keeps, samples.
pub const MAX_FF_DELAY: usize = 15;

/// What the switching part does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IsmcMode {
    /// No switching part: the loop-shaped PD controller alone.
    Pd,
    /// κσ/ε everywhere: a linear PID-like controller.
    Pid,
    /// κ·sat(σ/ε): PD for large σ, PID inside the boundary layer.
    Smc,
}

/// The discrete derivative of e used in σ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Derivative {
    /// (e(k) − e(k−1)) / ΔT: half a sample of lag.
    Backward,
    /// (3e(k) − 4e(k−1) + e(k−2)) / (2ΔT): second-order backward difference, less lag
    /// at low frequency, twice the gain at Nyquist.
    Bdf2,
}

/// Gains of the saturated integrator, the ones the tuner changes; built only through
/// [`IsmcGains::new`] (deserialising goes through it too).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawGains")]
pub struct IsmcGains {
    kappa: f64,
    eps: f64,
}

crate::error::message_error!(
    /// Gains that cannot be used.
    GainsError
);

#[derive(Deserialize)]
struct RawGains {
    kappa: f64,
    eps: f64,
}

impl TryFrom<RawGains> for IsmcGains {
    type Error = GainsError;
    fn try_from(r: RawGains) -> Result<Self, GainsError> {
        Self::new(r.kappa, r.eps)
    }
}

impl IsmcGains {
    /// Checks κ finite and ≥ 0, ε finite and > 0. κ = −0 is taken as 0 (it is the same gain, and
    /// a status reading "kappa -0" would only puzzle).
    pub fn new(kappa: f64, eps: f64) -> Result<Self, GainsError> {
        if !(kappa.is_finite() && kappa >= 0.0) {
            return Err(GainsError(format!(
                "kappa must be finite and >= 0, got {}",
                crate::show::short(kappa)
            )));
        }
        if !(eps.is_finite() && eps > 0.0) {
            return Err(GainsError(format!(
                "eps must be finite and > 0, got {}",
                crate::show::short(eps)
            )));
        }
        Ok(Self {
            kappa: kappa + 0.0,
            eps,
        })
    }

    /// κ ≥ 0, N: the level of the saturated integrator.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }

    /// ε > 0, m/s: the boundary-layer width of σ.
    pub fn eps(&self) -> f64 {
        self.eps
    }
}

/// Fixed parameters of the law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsmcParams {
    /// The loop-shaped feedback controller C_fb (eq. 22), error in m to force in N.
    pub cfb: FixedSs<8>,
    /// m, kg: the feedforward mass; γ = 1/m.
    pub mass_kg: f64,
    /// ΔT, s.
    pub period_s: f64,
    /// δ, samples of feedforward delay (3 in the paper).
    pub ff_delay: usize,
    /// Which switching part.
    pub mode: IsmcMode,
    /// Which discrete derivative in σ.
    pub derivative: Derivative,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct State {
    xc: SVector<f64, 8>,
    integral: f64,
    e_prev: [f64; 2],
    primed: bool,
    accel_hist: [f64; MAX_FF_DELAY + 1],
    head: usize,
}

/// The ISMC law.
#[derive(Debug, Clone, PartialEq)]
pub struct Ismc {
    params: IsmcParams,
    gains: IsmcGains,
    state: State,
}

impl Ismc {
    /// A law at rest. `params.ff_delay` is capped at [`MAX_FF_DELAY`] by construction.
    pub fn new(params: IsmcParams, gains: IsmcGains) -> Result<Self, GainsError> {
        if params.ff_delay > MAX_FF_DELAY {
            return Err(GainsError(format!(
                "feedforward delay {} exceeds {MAX_FF_DELAY} samples",
                params.ff_delay
            )));
        }
        Ok(Self {
            params,
            gains,
            state: State::default(),
        })
    }

    /// The gains in use.
    pub fn gains(&self) -> IsmcGains {
        self.gains
    }

    /// Replaces κ and ε from the next step on; every state is kept.
    pub fn set_gains(&mut self, gains: IsmcGains) {
        self.gains = gains;
    }

    /// The fixed parameters.
    pub fn params(&self) -> &IsmcParams {
        &self.params
    }
}

impl Derivative {
    /// de/dt at sample k from e(k) and the two errors before it, `[e(k−1), e(k−2)]`.
    #[inline]
    pub fn apply(self, e: f64, [e1, e2]: [f64; 2], period_s: f64) -> f64 {
        match self {
            Derivative::Backward => (e - e1) / period_s,
            Derivative::Bdf2 => (3.0 * e - 4.0 * e1 + e2) / (2.0 * period_s),
        }
    }
}

impl Law for Ismc {
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        let p = &self.params;
        let e = setpoint.position_m - measured_m;
        if !self.state.primed {
            self.state.e_prev = [e, e];
            self.state.primed = true;
        }

        let u_fb = p.cfb.step(&mut self.state.xc, e);
        self.state.integral += p.period_s * u_fb;
        let sigma =
            p.derivative.apply(e, self.state.e_prev, p.period_s) + self.state.integral / p.mass_kg;
        self.state.e_prev = [e, self.state.e_prev[0]];

        let IsmcGains { kappa, eps } = self.gains;
        let u_sw = match p.mode {
            IsmcMode::Pd => 0.0,
            IsmcMode::Pid => kappa * sigma / eps,
            IsmcMode::Smc => kappa * (sigma / eps).clamp(-1.0, 1.0),
        };

        // Ring buffer of accelerations: slot `head` receives a(k); a(k − δ) sits δ slots back.
        let len = MAX_FF_DELAY + 1;
        self.state.head = (self.state.head + 1) % len;
        self.state.accel_hist[self.state.head] = setpoint.accel_mps2;
        let u_ff = p.mass_kg * self.state.accel_hist[(self.state.head + len - p.ff_delay) % len];

        LawOutput {
            error_m: e,
            sliding: sigma,
            u_ff_n: u_ff,
            u_fb_n: u_fb,
            u_sw_n: u_sw,
            u_n: u_ff + u_fb + u_sw,
        }
    }

    fn reset(&mut self) {
        self.state = State::default();
    }
}
