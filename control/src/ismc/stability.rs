//! Stability of the ISMC loop inside the boundary layer, from the models.
//!
//! For |σ| ≤ ε the switching part is linear, u_smc = g·σ with g = κ/ε, so the whole loop is
//! LTI: u = (C_fb + g·M) e with M = D(z) + γ·I(z)·C_fb, where D is the discrete derivative of
//! e and I(z) = ΔT·z/(z − 1) the backward-Euler integral of u_fb (the forms of [`crate::ismc`]).
//! The largest g for which every closed-loop pole lies inside the unit circle bounds κ/ε:
//! above it the loop is unstable whenever σ enters the boundary layer.
//!
//! A command that reaches the plant a time d after its sample (a real-time loop's computation
//! and I/O) lowers the limit: the plant is then the delayed zero-order hold of
//! [`crate::lti::delayed`] with its held input as a state ([`with_input_delay`]), and the same
//! search runs on that loop ([`boundary_layer_gain_limit_delayed`]).

use crate::ismc::Derivative;
use crate::lti::{DiscreteSs, LtiError, with_input_delay};
use crate::models::StageModelFile;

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
///
/// Realised with C_fb once, u = (1 + (g/m)·I)·C_fb e + g·D e (the same transfer function as
/// C_fb + g·M, which would carry C_fb twice): 19 states for the seed-000 loop, not 27.
pub fn boundary_layer_loop(
    plant: &DiscreteSs,
    cfb: &DiscreteSs,
    mass_kg: f64,
    form: Derivative,
    g: f64,
) -> Result<DiscreteSs, LtiError> {
    let t = cfb.period_s;
    let with_integral =
        DiscreteSs::gain(1.0, t).parallel(&integral_system(t).scaled(g / mass_kg))?;
    let controller = with_integral
        .series(cfb)?
        .parallel(&derivative_system(form, t).scaled(g))?;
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

/// Finds the largest stable g: a geometric scan (×1.25) from a gain known to be stable (the
/// loop with a small g: the integrator pole just inside the unit circle) to the first unstable
/// one, at most `g_max_search`, then the crossing of the spectral radius through 1 inside that
/// bracket by regula falsi (Illinois), to 1e-12 relative.
///
/// The plant must be strictly proper, so that the loop's A is affine in g, A(g) = A₀ + g·A₁:
/// it is built twice, not once per gain. Its poles come from the balanced matrix
/// ([`DiscreteSs::poles`]): unbalanced, the entries from 1e-13 to 1e4 of this realisation
/// put the limit 7.6e-5 (backward) and 2.2e-4 (BDF2) relative above the frequency-response
/// answer; balanced, they agree to 5e-12 (`tests/ismc_stability.rs`).
pub fn boundary_layer_gain_limit(
    plant: &DiscreteSs,
    cfb: &DiscreteSs,
    mass_kg: f64,
    form: Derivative,
    g_max_search: f64,
) -> Result<Option<GainLimit>, LtiError> {
    if plant.d != 0.0 {
        return Err(LtiError(
            "the boundary-layer limit needs a strictly proper plant (D = 0)".into(),
        ));
    }
    let a0 = boundary_layer_loop(plant, cfb, mass_kg, form, 0.0)?;
    let a1 = &boundary_layer_loop(plant, cfb, mass_kg, form, 1.0)?.a - &a0.a;
    let radius = |g: f64| {
        DiscreteSs {
            a: &a0.a + &a1 * g,
            ..a0.clone()
        }
        .spectral_radius()
            - 1.0
    };
    let mut lo = 1.0;
    let mut f_lo = radius(lo);
    if f_lo >= 0.0 {
        return Ok(None);
    }
    let mut hi = lo;
    let mut f_hi = f_lo;
    while f_hi < 0.0 {
        (lo, f_lo) = (hi, f_hi);
        hi *= 1.25;
        if hi > g_max_search {
            return Ok(None);
        }
        f_hi = radius(hi);
    }
    // Illinois: the secant of a bracket, halving the weight of an end kept twice in a row.
    let mut moved = 0i8; // the end moved last: −1 lo, 1 hi
    for _ in 0..100 {
        if hi - lo <= 1e-12 * hi {
            break;
        }
        let mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo);
        let mid = if mid > lo && mid < hi {
            mid
        } else {
            0.5 * (lo + hi)
        };
        let f = radius(mid);
        if f < 0.0 {
            (lo, f_lo) = (mid, f);
            if moved == -1 {
                f_hi *= 0.5;
            }
            moved = -1;
        } else {
            (hi, f_hi) = (mid, f);
            if moved == 1 {
                f_lo *= 0.5;
            }
            moved = 1;
        }
    }
    Ok(Some(GainLimit {
        max_kappa_over_eps: lo,
        radius_at_half: radius(0.5 * lo) + 1.0,
    }))
}

/// [`boundary_layer_gain_limit`] for a loop whose command reaches the plant `command_delay_s`
/// after each sample (0 ≤ d ≤ T): the plant with the delayed zero-order hold, its previous
/// command a state. At d = 0 it is [`boundary_layer_gain_limit`] exactly (the same system).
pub fn boundary_layer_gain_limit_delayed(
    plant: &DiscreteSs,
    cfb: &DiscreteSs,
    mass_kg: f64,
    form: Derivative,
    command_delay_s: f64,
    g_max_search: f64,
) -> Result<Option<GainLimit>, LtiError> {
    let delayed = with_input_delay(plant, command_delay_s)?;
    boundary_layer_gain_limit(&delayed, cfb, mass_kg, form, g_max_search)
}

/// The κ/ε limit of a seed-000 model file's loop (its P and C_fb, mass m) for the derivative
/// `form` and a command delay `command_delay_s` (0 for the sample-aligned loop), N·s/m;
/// `None` if no boundary-layer gain is stable. The call a daemon makes at config load: about
/// 10 ms (`cargo bench -p control --bench stability`).
pub fn kappa_over_eps_limit(
    model: &StageModelFile,
    form: Derivative,
    command_delay_s: f64,
) -> Result<Option<f64>, LtiError> {
    Ok(boundary_layer_gain_limit_delayed(
        &model.plant(),
        &model.controller(),
        model.mass_kg(),
        form,
        command_delay_s,
        1e9,
    )?
    .map(|l| l.max_kappa_over_eps))
}
