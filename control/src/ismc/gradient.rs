//! Gradients of the ISMC error with respect to (κ, ε), for self-tuning (seed 000, Section 4).
//!
//! With everything but u_smc fixed, the loop is linear in u_smc: e = e₀ + G_e u_smc and
//! σ = σ₀ + G_σ u_smc, G_e and G_σ causal (G_σ strictly: u_smc(k) reaches σ from k+1 on).
//! Differentiating u_smc(k) = κ·sat(σ(k)/ε) gives, with Φ1(k) = 1 inside the boundary layer
//! and 0 outside (eq. 35):
//!
//! ```text
//! w_p(k) = ∂u_smc(k)/∂p = b_p(k) + (κ/ε)·Φ1(k)·(G_σ w_p)(k)
//! b_κ(k) = sat(σ(k)/ε)                 (= Φ1 σ/ε + Φ2, eqs. 34-36)
//! b_ε(k) = −(κ/ε²)·Φ1(k)·σ(k)          (the footnote-2 property removes the Φ derivatives)
//! ∂e/∂p  = G_e w_p
//! ```
//!
//! In lifted form this is ∂e/∂p = G_e (I − (κ/ε)Φ1 G_σ)⁻¹ b_p, with G_e = −S^P (39) and
//! G_σ = −S^P_mod (29-31): eqs. (37)-(38) with their slips mended (the 1/ε factors, κ/ε for
//! κ, and the order of the product). The gains act over the whole run, so the recursion runs
//! from the first sample and only the window's rows are returned.
//!
//! Two implementations that must agree: [`gradients_lifted`] builds the Toeplitz matrices
//! from the Markov parameters of the composed systems (the reference, O(n²) memory);
//! [`gradients_forward`] runs the same linear dynamics forward in time with the law's own
//! filters, O(n) time and O(1) state.

use std::ops::Range;

use nalgebra::{DMatrix, DVector, SVector};

use crate::ismc::stability::sigma_map;
use crate::ismc::{Derivative, IsmcGains, IsmcMode};
use crate::lti::{FixedSs, LtiError};
use crate::models::StageModelFile;

/// The model knowledge the gradients need: plant, C_fb, mass, sample time, the law's σ.
#[derive(Debug, Clone)]
pub struct SensitivityModel {
    plant: FixedSs<8>,
    cfb: FixedSs<8>,
    model: StageModelFile,
    mass_kg: f64,
    period_s: f64,
    derivative: Derivative,
}

impl SensitivityModel {
    /// From a stage model file and the law's discrete derivative.
    pub fn new(model: &StageModelFile, derivative: Derivative) -> Result<Self, LtiError> {
        let err = |e: crate::models::ModelError| LtiError(e.0);
        Ok(Self {
            plant: model.plant_fixed().map_err(err)?,
            cfb: model.controller_fixed().map_err(err)?,
            model: model.clone(),
            mass_kg: model.mass_kg(),
            period_s: model.period_s(),
            derivative,
        })
    }
}

/// ∂e/∂κ and ∂e/∂ε over the performance window (m/N and m/(m/s)).
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorGradients {
    /// ∂e/∂κ, one entry per window sample.
    pub de_dkappa: Vec<f64>,
    /// ∂e/∂ε, one entry per window sample.
    pub de_deps: Vec<f64>,
}

/// Φ1(k) and the direct terms b_κ(k), b_ε(k) from the measured σ(k).
#[inline]
fn switching_terms(sigma: f64, gains: IsmcGains, mode: IsmcMode) -> (f64, f64, f64) {
    let IsmcGains { kappa, eps } = gains;
    let x = sigma / eps;
    match mode {
        IsmcMode::Pd => (0.0, 0.0, 0.0),
        IsmcMode::Pid => (1.0, x, -kappa * x / eps),
        IsmcMode::Smc if x.abs() <= 1.0 => (1.0, x, -kappa * x / eps),
        IsmcMode::Smc => (0.0, x.signum(), 0.0),
    }
}

/// The sensitivity loop for one parameter direction: the plant model and the law's linear
/// filters driven by w instead of u_smc, with the real disturbances and setpoint removed.
struct Direction {
    xp: SVector<f64, 8>,
    xc: SVector<f64, 8>,
    integral: f64,
    e_prev: [f64; 2],
}

impl Direction {
    fn new() -> Self {
        Self {
            xp: SVector::zeros(),
            xc: SVector::zeros(),
            integral: 0.0,
            e_prev: [0.0; 2],
        }
    }

    /// One sample: returns the error sensitivity and σ's sensitivity, then applies w(σ_s).
    #[inline]
    fn step(&mut self, m: &SensitivityModel, w_of_sigma: impl Fn(f64) -> f64) -> f64 {
        let e = -m.plant.output(&self.xp, 0.0);
        let u_fb = m.cfb.step(&mut self.xc, e);
        self.integral += m.period_s * u_fb;
        let de = m.derivative.apply(e, self.e_prev, m.period_s);
        self.e_prev = [e, self.e_prev[0]];
        let sigma = de + self.integral / m.mass_kg;
        m.plant.advance(&mut self.xp, u_fb + w_of_sigma(sigma));
        e
    }
}

/// The gradients by running the sensitivity dynamics forward: O(n) time, O(1) state.
/// `sigma` is the σ of the run (measured or simulated) from its first sample; `window` the
/// samples whose rows are wanted.
pub fn gradients_forward(
    m: &SensitivityModel,
    sigma: &[f64],
    gains: IsmcGains,
    mode: IsmcMode,
    window: Range<usize>,
) -> ErrorGradients {
    let g = gains.kappa / gains.eps;
    let (mut dk, mut de) = (Direction::new(), Direction::new());
    let mut out = ErrorGradients {
        de_dkappa: Vec::with_capacity(window.len()),
        de_deps: Vec::with_capacity(window.len()),
    };
    for (k, &s) in sigma.iter().enumerate().take(window.end) {
        let (phi1, b_k, b_e) = switching_terms(s, gains, mode);
        let ek = dk.step(m, |ss| b_k + g * phi1 * ss);
        let ee = de.step(m, |ss| b_e + g * phi1 * ss);
        if window.contains(&k) {
            out.de_dkappa.push(ek);
            out.de_deps.push(ee);
        }
    }
    out
}

/// The gradients in lifted form, ∂e/∂p = G_e (I − (κ/ε)Φ1 G_σ)⁻¹ b_p, with the Toeplitz
/// matrices G_e = −S^P and G_σ = −S^P_mod built from the Markov parameters of the composed
/// systems over the run. O(n²) memory: a reference for tests and benchmarks.
pub fn gradients_lifted(
    m: &SensitivityModel,
    sigma: &[f64],
    gains: IsmcGains,
    mode: IsmcMode,
    window: Range<usize>,
) -> Result<ErrorGradients, LtiError> {
    let n = window.end.min(sigma.len());
    let plant = m.model.plant();
    let cfb = m.model.controller();
    // S^P = P/(1 + P C_fb): u_smc → y; S^P_mod = M S^P: u_smc → −σ.
    let sp = plant.feedback(&cfb)?;
    let sp_mod = sigma_map(&cfb, m.mass_kg, m.derivative)?.series(&sp)?;
    let h_e: Vec<f64> = sp.impulse_response(n).into_iter().map(|h| -h).collect();
    let h_s: Vec<f64> = sp_mod.impulse_response(n).into_iter().map(|h| -h).collect();
    let toeplitz = |h: &[f64]| DMatrix::from_fn(n, n, |i, j| if i >= j { h[i - j] } else { 0.0 });
    let (ge, gs) = (toeplitz(&h_e), toeplitz(&h_s));

    let g = gains.kappa / gains.eps;
    let terms: Vec<(f64, f64, f64)> = sigma[..n]
        .iter()
        .map(|&s| switching_terms(s, gains, mode))
        .collect();
    let phi1 = DVector::from_iterator(n, terms.iter().map(|t| t.0));
    // I − g Φ1 G_σ is lower triangular with a unit diagonal (G_σ is strictly causal).
    let mut lhs = gs;
    for (mut row, &p) in lhs.row_iter_mut().zip(phi1.iter()) {
        row *= -g * p;
    }
    lhs += DMatrix::identity(n, n);
    let solve = |b: DVector<f64>| -> Result<Vec<f64>, LtiError> {
        let w = lhs
            .solve_lower_triangular(&b)
            .ok_or_else(|| LtiError("singular lifted system".into()))?;
        let de = &ge * w;
        Ok(de.as_slice()[window.start.min(n)..n].to_vec())
    };
    Ok(ErrorGradients {
        de_dkappa: solve(DVector::from_iterator(n, terms.iter().map(|t| t.1)))?,
        de_deps: solve(DVector::from_iterator(n, terms.iter().map(|t| t.2)))?,
    })
}
