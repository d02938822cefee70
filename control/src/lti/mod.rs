//! Linear time-invariant systems, single input and single output.
//!
//! Two representations with two jobs: [`DiscreteSs`] (heap matrices) for analysis and
//! composition, where sizes add up; [`FixedSs`] (const-generic matrices) for the sample
//! loop, where a step must not allocate.

mod analysis;
mod continuous;
mod discrete;
mod fixed;

pub use analysis::{LoopMargins, loop_margins};
pub use continuous::ContinuousSs;
pub use discrete::DiscreteSs;
pub use fixed::FixedSs;

/// Matrices that do not fit together, or a request that makes no sense for the system.
#[derive(Debug, Clone, PartialEq)]
pub struct LtiError(pub String);

impl std::fmt::Display for LtiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for LtiError {}
