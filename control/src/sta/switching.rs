//! The switching functions of the super-twisting family (eqs. 10-13 and the baselines of
//! Section 4) and the acceleration-scheduled gains h1, h2.
//!
//! Φ2 = Φ1'·Φ1 is always evaluated in closed form: Φ1' is singular at s = 0 for every
//! family member (the exponent is 1/2 there), the product is not.

use serde::{Deserialize, Serialize};

/// Which Φ1 (and so Φ2) the switching law uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "kind")]
pub enum Switching {
    /// Φ1 = |s|^{1/2} sgn s + h3 s (CGSTA with h3 = 0, LVGSTA, FCGSTA).
    Classic {
        /// h3 ≥ 0, the linear term (Moreno's variable-gain STA).
        h3: f64,
    },
    /// Φ1 = |s|^{α(s)} sgn s, α(s) = (4|s| + 1)/(2(|s| + 1)) (eqs. 11, 13): exponent 1/2
    /// near the surface, rising to 2 far from it.
    Proposed,
}

/// α(s) of eq. (13).
pub fn alpha(s: f64) -> f64 {
    let m = s.abs();
    (4.0 * m + 1.0) / (2.0 * (m + 1.0))
}

impl Switching {
    /// Φ1(s).
    pub fn phi1(&self, s: f64) -> f64 {
        self.phi(s).0
    }

    /// Φ2(s) = Φ1'(s) Φ1(s), closed form, bounded: the limit at 0± is ±1/2, and Φ2(0) = 0.
    pub fn phi2(&self, s: f64) -> f64 {
        self.phi(s).1
    }

    /// (Φ1(s), Φ2(s)) together, sharing one logarithm for the proposed form.
    #[inline]
    pub fn phi(&self, s: f64) -> (f64, f64) {
        let m = s.abs();
        if m == 0.0 {
            return (0.0, 0.0);
        }
        let (phi1, phi2) = match *self {
            // Φ2 = (½ m^{−½} + h3)(m^{½} + h3 m) = ½ + (3/2) h3 m^{½} + h3² m.
            Switching::Classic { h3 } => {
                let r = m.sqrt();
                (r + h3 * m, 0.5 + 1.5 * h3 * r + h3 * h3 * m)
            }
            // Φ1 = m^α, Φ1' = m^α (α' ln m + α/m), α' = 3/(2(m+1)²), so
            // Φ2 = α m^{2α−1} + α' m^{2α} ln m, and 2α − 1 = 3m/(m+1) keeps m^{2α−1} → 1.
            Switching::Proposed => {
                let a = alpha(m);
                let da = 1.5 / ((m + 1.0) * (m + 1.0));
                let ln_m = m.ln();
                let p = (3.0 * m / (m + 1.0) * ln_m).exp();
                ((a * ln_m).exp(), a * p + da * p * m * ln_m)
            }
        };
        (phi1.copysign(s), phi2.copysign(s))
    }
}

/// A gain scheduled on the reference acceleration: h = per_accel·|r̈| + base (Table I,
/// Section 4.A.3; the paper prints 0.1v̇ + 50 and uses |v̇| in Remark 2 and the experiments).
/// A constant gain has `per_accel` = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelGain {
    /// Slope, per m/s² of reference acceleration.
    pub per_accel: f64,
    /// Value at rest.
    pub base: f64,
}

impl AccelGain {
    /// The constant gain `h`.
    pub fn constant(h: f64) -> Self {
        Self {
            per_accel: 0.0,
            base: h,
        }
    }

    /// The gain at reference acceleration `accel_mps2`.
    #[inline]
    pub fn at(&self, accel_mps2: f64) -> f64 {
        self.per_accel * accel_mps2.abs() + self.base
    }

    pub(crate) fn is_valid(&self) -> bool {
        self.per_accel.is_finite()
            && self.per_accel >= 0.0
            && self.base.is_finite()
            && self.base >= 0.0
    }
}
