//! The models of the papers, read from the data files in `control/models/`.
//!
//! A daemon or emulator reads a model file from disk and hands the text to
//! [`StageModelFile::from_json`]; the files shipped with the project are also compiled in
//! ([`seed000`]) so examples and tests need no path.

mod seed000;
mod seed002;

pub use seed000::{SEED000_JSON, StageModelFile, StateSpaceData, seed000};
pub use seed002::{Fig4, SEED002_JSON, Seed002, StepDisturbance, seed002};

crate::error::message_error!(
    /// A model file that cannot be used.
    ModelError
);
