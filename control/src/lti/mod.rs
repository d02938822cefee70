//! Linear time-invariant systems, single input and single output.
//!
//! Two representations with two jobs: [`DiscreteSs`] (heap matrices) for analysis and
//! composition, where sizes add up; [`FixedSs`] (const-generic matrices) for the sample
//! loop, where a step must not allocate. [`ContinuousSs`] for the stage between samples:
//! [`delayed`] holds a command that arrives inside the period.

mod analysis;
mod continuous;
pub mod delayed;
mod discrete;
mod fixed;
pub mod matrix;

pub use analysis::{LoopMargins, loop_margins};
pub use continuous::ContinuousSs;
pub use delayed::{DelayedZoh, with_input_delay};
pub use discrete::DiscreteSs;
pub use fixed::FixedSs;

crate::error::message_error!(
    /// Matrices that do not fit together, or a request that makes no sense for the system.
    LtiError
);

/// Checks that A (n×n), B (n) and C (n) fit together.
fn check_sizes(a: &nalgebra::DMatrix<f64>, b_len: usize, c_len: usize) -> Result<(), LtiError> {
    let n = a.nrows();
    if a.ncols() != n || b_len != n || c_len != n {
        return Err(LtiError(format!(
            "state-space sizes do not fit: A {}x{}, B {b_len}, C {c_len}",
            a.nrows(),
            a.ncols()
        )));
    }
    Ok(())
}
