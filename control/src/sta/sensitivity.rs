//! Forward sensitivities of the PFVSTA closed loop, ∂e/∂θ for θ among k1, k2, a and the
//! coefficients of h1, h2, for self-tuning (issue 15).
//!
//! The loop is the law of [`super::SuperTwisting`] on a linear plant x⁺ = A x + B u,
//! y = C x. With the measurement noise, the disturbances and the reference independent of θ,
//! the tangent η = ∂e/∂θ obeys the same loop linearised along the run: ξ⁺ = A ξ + B ∂u,
//! η = C ξ, and ∂u is the law's tangent, term by term (backward differences stay backward
//! differences, and the fractional operator is linear, so ∂D^{ξ−1}[sig(e)^a] is a second
//! [`StreamingGl`] of the same order fed by ∂sig(e)^a). Everything the tangent needs is in
//! a measured trace — e, s and r̈ of each sample — plus a model of the plant, so a live
//! tuner can compute it from what the loop recorded ([`Signals`]).
//!
//! Where the law is not differentiable the derivative is a secant over ±δ
//! ([`Smoothing`]), (f(x+δ) − f(x−δ))/(2δ), of the law's own functions:
//! - sig(e)^a at e = 0 (a < 1: a|e|^{a−1} is infinite there) and (1/a)|e|^{1/a−1} at 0
//!   (its derivative is infinite for 1/2 < a < 1);
//! - Φ1 at s = 0 (exponent 1/2) and Φ2, which jumps from −1/2 to +1/2 across s = 0: its
//!   secant is a box of area 1 and width 2δ. Averaged over the noise that makes s cross 0,
//!   the box has the expected effect of the jump for any δ small against the spread of s.
//!
//! So a tiny δ gives the derivative of the very run (checked against finite differences
//! of the simulation, noise included), and a δ a few times the spread of s the gradient of
//! J smoothed at the scale of the chattering, which is what a step of several per cent
//! needs (see [`super::tuning::TunerConfig`]).
//!
//! ξ changes the operator's weights, not a coefficient: it has no tangent here (its
//! sensitivity is taken by finite differences of the simulation, and it is not tuned).

use nalgebra::SVector;

use super::{Switching, sig};
use crate::any_law::PfvstaSpec;
use crate::fractional::{FractionalError, StreamingGl};
use crate::lti::FixedSs;
use crate::sim::Trace;

/// A parameter of PFVSTA.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PfvstaParam {
    /// k1, the weight of the fractional term.
    K1,
    /// k2, the weight of the power term.
    K2,
    /// a, the exponent of the surface.
    A,
    /// h1 at rest.
    H1Base,
    /// h1's slope in |r̈|.
    H1PerAccel,
    /// h2 at rest.
    H2Base,
    /// h2's slope in |r̈|.
    H2PerAccel,
    /// ξ, the order of the fractional operator (no tangent: see the module docs).
    Xi,
}

impl PfvstaParam {
    /// Every parameter, in the order of the tables.
    pub const ALL: [Self; 8] = [
        Self::K1,
        Self::K2,
        Self::A,
        Self::H1Base,
        Self::H1PerAccel,
        Self::H2Base,
        Self::H2PerAccel,
        Self::Xi,
    ];

    /// The name in the tables and the JSON, the law's own ([`crate::law_params`]).
    pub fn name(self) -> &'static str {
        match self {
            Self::K1 => "k1",
            Self::K2 => "k2",
            Self::A => "a",
            Self::H1Base => "h1_base",
            Self::H1PerAccel => "h1_per_accel",
            Self::H2Base => "h2_base",
            Self::H2PerAccel => "h2_per_accel",
            Self::Xi => "xi",
        }
    }

    /// Its value in `spec`.
    pub fn get(self, spec: &PfvstaSpec) -> f64 {
        match self {
            Self::K1 => spec.k1,
            Self::K2 => spec.k2,
            Self::A => spec.a,
            Self::H1Base => spec.h1.base,
            Self::H1PerAccel => spec.h1.per_accel,
            Self::H2Base => spec.h2.base,
            Self::H2PerAccel => spec.h2.per_accel,
            Self::Xi => spec.xi,
        }
    }

    /// `spec` with this parameter set to `value`.
    pub fn with(self, mut spec: PfvstaSpec, value: f64) -> PfvstaSpec {
        match self {
            Self::K1 => spec.k1 = value,
            Self::K2 => spec.k2 = value,
            Self::A => spec.a = value,
            Self::H1Base => spec.h1.base = value,
            Self::H1PerAccel => spec.h1.per_accel = value,
            Self::H2Base => spec.h2.base = value,
            Self::H2PerAccel => spec.h2.per_accel = value,
            Self::Xi => spec.xi = value,
        }
        spec
    }
}

/// The signals of a run the tangent is computed from, one entry per sample from the
/// first sample of the run (the law's state starts there).
#[derive(Debug, Clone, Copy)]
pub struct Signals<'a> {
    /// The first sample the parameters are in force (0 in simulation; on the machine the
    /// trial's first cycle, after the law's reset): the tangent is 0 before it.
    pub first_tried: usize,
    /// The error the law saw, r − y_measured (the trace's sign), m.
    pub error_m: &'a [f64],
    /// The law's s, m/s.
    pub sliding: &'a [f64],
    /// The reference acceleration, m/s².
    pub accel_mps2: &'a [f64],
}

impl<'a> From<&'a Trace> for Signals<'a> {
    fn from(t: &'a Trace) -> Self {
        Self {
            first_tried: 0,
            error_m: &t.e_m,
            sliding: &t.sliding,
            accel_mps2: &t.a_mps2,
        }
    }
}

/// The half-widths of the secant derivatives (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Smoothing {
    /// δ for the functions of e, m.
    pub e_m: f64,
    /// δ for Φ1 and Φ2, m/s.
    pub s_mps: f64,
}

/// (f(x+δ) − f(x−δ))/(2δ).
#[inline]
fn secant(f: impl Fn(f64) -> f64, x: f64, delta: f64) -> f64 {
    (f(x + delta) - f(x - delta)) / (2.0 * delta)
}

/// ln|x|, with x ln|x| → 0 in mind: 0 at x = 0, where every term it multiplies vanishes.
#[inline]
fn ln_abs(x: f64) -> f64 {
    if x == 0.0 { 0.0 } else { x.abs().ln() }
}

/// The explicit partial derivatives of the law's terms at one sample, for one parameter.
#[derive(Debug, Clone, Copy, Default)]
struct Direct {
    k1: f64,
    k2: f64,
    /// ∂sig(e)^a/∂θ.
    sig_a: f64,
    /// ∂sig(e)^{1/a}/∂θ.
    power: f64,
    /// ∂q/∂θ, q = (1/a)|e|^{1/a−1}.
    q: f64,
    h1: f64,
    h2: f64,
}

/// One parameter's tangent loop.
#[derive(Debug, Clone)]
struct Direction {
    param: PfvstaParam,
    x: SVector<f64, 2>,
    eta_prev: f64,
    /// ∂D^{ξ−1}[sig(e)^a], the operator's tangent.
    fractional: StreamingGl,
    fractional_prev: f64,
    /// ∂ of the integral of (10), V.
    integral_v: f64,
}

/// The law's values at one sample that every direction shares.
#[derive(Debug, Clone, Copy)]
struct Point {
    e: f64,
    e_dot: f64,
    /// D^{ξ−1}[sig(e)^a] now and its backward difference.
    f: f64,
    f_rate: f64,
    /// d sig(e)^a/de, q = d sig(e)^{1/a}/de = (1/a)|e|^{1/a−1}, dq/de.
    dsig_a: f64,
    q: f64,
    dq: f64,
    phi1: f64,
    phi2: f64,
    dphi1: f64,
    dphi2: f64,
    accel: f64,
}

/// ∂(r − y)/∂θ for each parameter in `params` (in that order), one entry per sample of
/// `signals`, for the PFVSTA law `spec` at `period_s` on the plant `plant` (the nominal
/// model, for a live tuner). Refuses ξ, which has no tangent.
pub fn sensitivities(
    signals: Signals<'_>,
    spec: &PfvstaSpec,
    period_s: f64,
    plant: &FixedSs<2>,
    params: &[PfvstaParam],
    smoothing: Smoothing,
) -> Result<Vec<Vec<f64>>, FractionalError> {
    if params.contains(&PfvstaParam::Xi) {
        return Err(FractionalError(
            "ξ changes the fractional operator's weights: it has no forward sensitivity".into(),
        ));
    }
    let order = 1.0 - spec.xi;
    let mut operator = StreamingGl::new(order, period_s)?;
    let mut dirs = params
        .iter()
        .map(|&param| {
            Ok(Direction {
                param,
                x: SVector::zeros(),
                eta_prev: 0.0,
                fractional: StreamingGl::new(order, period_s)?,
                fractional_prev: 0.0,
                integral_v: 0.0,
            })
        })
        .collect::<Result<Vec<_>, FractionalError>>()?;
    let n = signals.error_m.len();
    let mut out = vec![Vec::with_capacity(n); params.len()];
    let (mut e_prev, mut f_prev) = (None, 0.0);
    let switching = Switching::Proposed;
    let p = 1.0 / spec.a;
    let q_of = |e: f64| p * e.abs().powf(p - 1.0);
    for k in 0..n {
        // The paper's e = y − r, as the law uses it.
        let e = -signals.error_m[k];
        let e_dot = e_prev.map_or(0.0, |ep| (e - ep) / period_s);
        e_prev = Some(e);
        let f = operator.step(sig(e, spec.a));
        let s = signals.sliding[k];
        let (phi1, phi2) = switching.phi(s);
        let pt = Point {
            e,
            e_dot,
            f,
            f_rate: (f - f_prev) / period_s,
            dsig_a: secant(|x| sig(x, spec.a), e, smoothing.e_m),
            q: q_of(e),
            dq: secant(q_of, e, smoothing.e_m),
            phi1,
            phi2,
            dphi1: secant(|x| switching.phi1(x), s, smoothing.s_mps),
            dphi2: secant(|x| switching.phi2(x), s, smoothing.s_mps),
            accel: signals.accel_mps2[k],
        };
        f_prev = f;
        for (d, o) in dirs.iter_mut().zip(&mut out) {
            // Before the parameters are in force nothing depends on them. The tangent of the
            // trace's r − y is −η.
            let eta = match k >= signals.first_tried {
                true => d.step(&pt, spec, period_s, plant, k == signals.first_tried),
                false => 0.0,
            };
            o.push(-eta);
        }
    }
    Ok(out)
}

impl Direction {
    fn direct(&self, pt: &Point, spec: &PfvstaSpec) -> Direct {
        let a = spec.a;
        let mut d = Direct::default();
        match self.param {
            PfvstaParam::K1 => d.k1 = 1.0,
            PfvstaParam::K2 => d.k2 = 1.0,
            PfvstaParam::A => {
                let ln = ln_abs(pt.e);
                d.sig_a = sig(pt.e, a) * ln;
                d.power = -sig(pt.e, 1.0 / a) * ln / (a * a);
                d.q = -pt.q / a * (1.0 + ln / a);
            }
            PfvstaParam::H1Base => d.h1 = 1.0,
            PfvstaParam::H1PerAccel => d.h1 = pt.accel.abs(),
            PfvstaParam::H2Base => d.h2 = 1.0,
            PfvstaParam::H2PerAccel => d.h2 = pt.accel.abs(),
            PfvstaParam::Xi => unreachable!("refused in sensitivities"),
        }
        d
    }

    /// One sample of the tangent loop: returns η = ∂e/∂θ, then applies ∂u.
    fn step(
        &mut self,
        pt: &Point,
        spec: &PfvstaSpec,
        period_s: f64,
        plant: &FixedSs<2>,
        first: bool,
    ) -> f64 {
        let d = self.direct(pt, spec);
        let eta = plant.output(&self.x, 0.0);
        if first {
            self.eta_prev = eta;
        }
        // ė and v are backward differences of e and y; r does not depend on θ.
        let eta_dot = (eta - self.eta_prev) / period_s;
        self.eta_prev = eta;

        let g = self.fractional.step(pt.dsig_a * eta + d.sig_a);
        let g_rate = (g - self.fractional_prev) / period_s;
        self.fractional_prev = g;
        let d_fractional = d.k1 * pt.f + spec.k1 * g;
        let d_fractional_rate = d.k1 * pt.f_rate + spec.k1 * g_rate;
        let d_power = d.k2 * sig(pt.e, 1.0 / spec.a) + spec.k2 * (d.power + pt.q * eta);
        let d_s = eta_dot + d_fractional + d_power;
        let d_power_rate =
            d.k2 * pt.q * pt.e_dot + spec.k2 * ((d.q + pt.dq * eta) * pt.e_dot + pt.q * eta_dot);

        let nominal = spec.nominal;
        let d_u_fb = (nominal.tv * eta_dot - d_fractional_rate - d_power_rate) / nominal.k;
        let (h1, h2) = (spec.h1.at(pt.accel), spec.h2.at(pt.accel));
        self.integral_v += period_s * (d.h2 * pt.phi2 + h2 * pt.dphi2 * d_s) / nominal.k;
        let d_u = d_u_fb - (d.h1 * pt.phi1 + h1 * pt.dphi1 * d_s) / nominal.k - self.integral_v;
        plant.advance(&mut self.x, d_u);
        eta
    }
}
