//! The sliding surfaces of seed 002 in one form,
//!
//! s = ė + k1 D^{ξ−1}[sig(e)^a] + k2 sig(e)^{1/a}   (eq. 8, read with 1/a for 1/α),
//!
//! which is the linear surface (LSS) for k1 = 0, a = 1, the fractional surface (FSS) for
//! a = 1, and the proposed surface for a < 1. Along with s it returns the two feedback
//! terms of the equivalent control (14): k1 d/dt D^{ξ−1}[sig(e)^a], as the exact discrete
//! difference of the very operator used in s, and d/dt k2 sig(e)^{1/a} = (k2/a)|e|^{1/a−1} ė.

use serde::{Deserialize, Serialize};

use crate::fractional::StreamingGl;
use crate::ismc::GainsError;

/// sig(x)^p = sgn(x)|x|^p.
#[inline]
pub fn sig(x: f64, p: f64) -> f64 {
    pow(x.abs(), p).copysign(x)
}

/// m^p for m ≥ 0, with the exponents the paper uses (a = 1/2, so 1/2, 1 and 2) exact and
/// without a `powf`, which is most of the cost of a step.
#[inline]
fn pow(m: f64, p: f64) -> f64 {
    if p == 1.0 {
        m
    } else if p == 0.5 {
        m.sqrt()
    } else if p == 2.0 {
        m * m
    } else {
        m.powf(p)
    }
}

/// The surface coefficients. Units: e in m, ė and s in m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceParams {
    /// k1 ≥ 0, weight of the fractional term (0: no fractional term).
    pub k1: f64,
    /// k2 ≥ 0, weight of the power term.
    pub k2: f64,
    /// ξ ∈ (0, 1): D^{ξ−1} is an integral of order 1 − ξ. Unused when k1 = 0.
    pub xi: f64,
    /// a ∈ (0, 1]: exponent of the fractional term, its inverse that of the power term.
    pub a: f64,
}

impl SurfaceParams {
    /// The linear surface s = ė + k2 e.
    pub fn linear(k2: f64) -> Self {
        Self {
            k1: 0.0,
            k2,
            xi: 0.5,
            a: 1.0,
        }
    }

    pub(crate) fn check(&self) -> Result<(), GainsError> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !(ok(self.k1) && ok(self.k2)) {
            return Err(GainsError(format!(
                "k1, k2 must be finite and >= 0, got {}, {}",
                self.k1, self.k2
            )));
        }
        if !(self.a > 0.0 && self.a <= 1.0) {
            return Err(GainsError(format!("a must be in (0, 1], got {}", self.a)));
        }
        if self.k1 > 0.0 && !(self.xi > 0.0 && self.xi < 1.0) {
            return Err(GainsError(format!("xi must be in (0, 1), got {}", self.xi)));
        }
        Ok(())
    }
}

/// s and the feedback terms of u_eq for one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSample {
    /// The sliding variable, m/s.
    pub s: f64,
    /// k1 · (F(k) − F(k−1))/ΔT, F = D^{ξ−1}[sig(e)^a], m/s².
    pub fractional_rate: f64,
    /// (k2/a)|e|^{1/a−1} ė, m/s².
    pub power_rate: f64,
}

/// A sliding surface with its fractional-operator state.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    params: SurfaceParams,
    period_s: f64,
    fractional: Option<StreamingGl>,
    previous: f64,
}

impl Surface {
    /// The surface at rest; the fractional operator is built (and allocated) here.
    pub fn new(params: SurfaceParams, period_s: f64) -> Result<Self, GainsError> {
        params.check()?;
        let fractional = if params.k1 > 0.0 {
            Some(
                StreamingGl::new(1.0 - params.xi, period_s)
                    .map_err(|e| GainsError(e.to_string()))?,
            )
        } else {
            None
        };
        Ok(Self {
            params,
            period_s,
            fractional,
            previous: 0.0,
        })
    }

    /// The coefficients.
    pub fn params(&self) -> &SurfaceParams {
        &self.params
    }

    /// Whether the fractional operator was built (k1 > 0 at construction): only then can a
    /// live k1 be above 0.
    pub fn has_fractional_term(&self) -> bool {
        self.fractional.is_some()
    }

    /// k1, k2 and a from the next step on (ξ is the operator's and stays), checked by
    /// [`SurfaceParams::check`] and with k1 = 0 unless [`Self::has_fractional_term`]. The
    /// operator's memory is kept: k1 scales its output from now on (s moves by Δk1·F at
    /// once, F's rate does not see the change), and the past inputs sig(e)^a it holds keep
    /// the old a, the new a shaping only the inputs from now on; the power term k2 sig(e)^{1/a}
    /// takes both at once.
    pub(crate) fn set_coefficients(&mut self, k1: f64, k2: f64, a: f64) {
        self.params.k1 = k1;
        self.params.k2 = k2;
        self.params.a = a;
    }

    /// s and the u_eq terms for error `e_m` and its rate `e_dot_mps`.
    #[inline]
    pub fn step(&mut self, e_m: f64, e_dot_mps: f64) -> SurfaceSample {
        let SurfaceParams { k1, k2, a, .. } = self.params;
        let (fractional, fractional_rate) = match self.fractional.as_mut() {
            Some(op) => {
                let f = op.step(sig(e_m, a));
                let rate = (f - self.previous) / self.period_s;
                self.previous = f;
                (k1 * f, k1 * rate)
            }
            None => (0.0, 0.0),
        };
        let power = k2 * sig(e_m, 1.0 / a);
        let power_rate = k2 / a * pow(e_m.abs(), 1.0 / a - 1.0) * e_dot_mps;
        SurfaceSample {
            s: e_dot_mps + fractional + power,
            fractional_rate,
            power_rate,
        }
    }

    /// Forgets the past.
    pub fn reset(&mut self) {
        if let Some(op) = self.fractional.as_mut() {
            op.reset();
        }
        self.previous = 0.0;
    }
}
