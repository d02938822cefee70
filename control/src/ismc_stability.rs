//! Stability of the ISMC loop inside the boundary layer, from the models.
//!
//! For |σ| ≤ ε the switching part is linear, u_smc = g·σ with g = κ/ε, so the whole loop is
//! LTI: u = (C_fb + g·M) e with M = D(z) + γ·I(z)·C_fb, where D is the discrete derivative of
//! e and I(z) = ΔT·z/(z − 1) the backward-Euler integral of u_fb (the forms of [`crate::ismc`]).
//! The largest g for which every closed-loop pole lies inside the unit circle bounds κ/ε:
//! above it the loop is unstable whenever σ enters the boundary layer.

use crate::ismc::Derivative;
use crate::lti::{DiscreteSs, LtiError};

/// The discrete derivative of [`crate::ismc`] as a system from e to de/dt.
pub fn derivative_system(form: Derivative, period_s: f64) -> DiscreteSs {
    use nalgebra::{DMatrix, DVector, RowDVector};
    let t = period_s;
    match form {
        Derivative::Backward => DiscreteSs {
            a: DMatrix::zeros(1, 1),
            b: DVector::from_element(1, 1.0),
            c: RowDVector::from_element(1, -1.0 / t),
            d: 1.0 / t,
            period_s,
        },
        Derivative::Bdf2 => DiscreteSs {
            a: DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 1.0, 0.0]),
            b: DVector::from_column_slice(&[1.0, 0.0]),
            c: RowDVector::from_row_slice(&[-4.0 / (2.0 * t), 1.0 / (2.0 * t)]),
            d: 3.0 / (2.0 * t),
            period_s,
        },
    }
}

/// The backward-Euler integral ΔT·z/(z − 1): I(k) = I(k−1) + ΔT·u(k).
pub fn integral_system(period_s: f64) -> DiscreteSs {
    use nalgebra::{DMatrix, DVector, RowDVector};
    DiscreteSs {
        a: DMatrix::from_element(1, 1, 1.0),
        b: DVector::from_element(1, period_s),
        c: RowDVector::from_element(1, 1.0),
        d: period_s,
        period_s,
    }
}

/// M(z), the map from e to σ: D(z) + (1/m)·I(z)·C_fb(z).
pub fn sigma_map(cfb: &DiscreteSs, mass_kg: f64, form: Derivative) -> Result<DiscreteSs, LtiError> {
    let t = cfb.period_s;
    let integral_of_ufb = integral_system(t).series(cfb)?.scaled(1.0 / mass_kg);
    derivative_system(form, t).parallel(&integral_of_ufb)
}

/// The closed loop with u = (C_fb + g·M) e, e = −y, as one system (its poles decide).
pub fn boundary_layer_loop(
    plant: &DiscreteSs,
    cfb: &DiscreteSs,
    mass_kg: f64,
    form: Derivative,
    g: f64,
) -> Result<DiscreteSs, LtiError> {
    let controller = cfb.parallel(&sigma_map(cfb, mass_kg, form)?.scaled(g))?;
    plant
        .series(&controller)?
        .feedback(&DiscreteSs::gain(1.0, plant.period_s))
}

/// The range of g = κ/ε (N·s/m) with a stable loop inside the boundary layer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GainLimit {
    /// Largest stable κ/ε, N·s/m.
    pub max_kappa_over_eps: f64,
    /// Spectral radius of the loop at half that gain (how stable the working range is).
    pub radius_at_half: f64,
}

/// Finds the largest stable g by bisection on the closed-loop spectral radius, between a
/// gain known to be stable (the loop with a small g: the integrator pole just inside the
/// unit circle) and the first unstable one on a geometric scan up to `g_max_search`.
pub fn boundary_layer_gain_limit(
    plant: &DiscreteSs,
    cfb: &DiscreteSs,
    mass_kg: f64,
    form: Derivative,
    g_max_search: f64,
) -> Result<Option<GainLimit>, LtiError> {
    let radius = |g: f64| -> Result<f64, LtiError> {
        Ok(boundary_layer_loop(plant, cfb, mass_kg, form, g)?.spectral_radius())
    };
    let mut lo = 1.0;
    if radius(lo)? >= 1.0 {
        return Ok(None);
    }
    let mut hi = lo;
    while radius(hi)? < 1.0 {
        lo = hi;
        hi *= 1.25;
        if hi > g_max_search {
            return Ok(None);
        }
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if radius(mid)? < 1.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(Some(GainLimit {
        max_kappa_over_eps: lo,
        radius_at_half: radius(0.5 * lo)?,
    }))
}
