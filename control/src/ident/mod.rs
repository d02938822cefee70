//! Identification of the stage in closed loop: measure the plant's frequency response (FRF)
//! with the loop running, and fit the seed-000 model structure to it.
//!
//! Three steps, each its own module:
//! - [`multisine`]: the excitation, a sum of cosines of equal amplitude on the DFT lines of a
//!   record of N samples between F1 and F2, with random phases from a seed. Periodic in N, so
//!   once the loop is in periodic steady state every period's DFT on those lines is exact (no
//!   leakage, no window).
//! - [`frf`]: the closed-loop estimator. The excitation r is added to the command, so the
//!   plant input is u = r + u_ctrl and, with y = P u + v (v the sensor noise and everything
//!   else not caused by r): U = S R + (noise), Y = S_P R + (noise), S = 1/(1 + P C),
//!   S_P = P S. The estimator is the indirect one, P̂ = Ŝ_P / Ŝ = Ȳ / Ū with Ȳ, Ū the DFT
//!   lines averaged over the periods after the transient. Because r is known exactly and is
//!   independent of the noise, E[Ȳ] = S_P R and E[Ū] = S R: each average is unbiased, and
//!   their ratio is consistent (its bias falls as 1/(periods · SNR_u²)). The direct estimate
//!   from u and y alone, Σ Y Ū*/Σ |U|², is not: the noise reaches u through the controller,
//!   so u and v are correlated and it is biased toward −1/C wherever the noise dominates.
//!   Per line: the period-to-period variances of U and Y, their covariance, the variance of
//!   P̂ that follows, and the coherence.
//! - [`fit`]: a weighted nonlinear least-squares (Levenberg-Marquardt) fit of the repaired
//!   seed-000 plant structure (rigid-body mass, anti-resonance, two resonances, second-order
//!   all-pass, optional whole-sample delay), weights from the per-line variance, written as a
//!   model file in the format of `control/models/seed000-wafer-stage.json`.

pub mod fit;
pub mod frf;
pub mod multisine;

pub use fit::{BandResidual, FitOptions, StageFit, StageParams, fit_stage};
pub use frf::{Frf, estimate_frf};
pub use multisine::{ExcitationPlayer, Multisine, MultisineSpec, Phases};

crate::error::message_error!(
    /// An identification request or record that cannot be used.
    IdentError
);
