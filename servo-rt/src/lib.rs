//! What every real-time process of the servo stack sets up the same way: the thread
//! (pinning, SCHED_FIFO, timer slack, locked and pre-faulted memory), the clock and its
//! sleeps, a counting allocator that proves a thread allocates nothing, termination
//! signals, and logging.
//!
//! The daemon's loop, the plant side's sampling thread, the tuner's trace reader and the
//! benchmarks all use these, so a rule about real-time set-up has one owner.

pub mod alloc;
pub mod clock;
pub mod config_error;
pub mod logging;
pub mod signals;
pub mod thread;

pub use clock::{now_ns, sleep_for, sleep_until};
pub use thread::{RtReport, RtRequest};
