//! The recorder of the servo stack: records every stream of an axis to MCAP (zstd chunks,
//! summary with index and statistics, JSON Schema + JSON messages that standard tools
//! decode), and reads, replays and recovers those recordings.
//!
//! The library is the `recorder` binary's parts, kept apart from its command line so the
//! benchmark drives the same writer. Other binaries of the stack read recordings with the
//! `mcap` crate directly (the format is described in [`codec`]).

pub mod codec;
pub mod info;
pub mod read;
pub mod record;
pub mod recover;
pub mod replay;
pub mod writer;
