//! The pure heart of the servo stack: discrete LTI models, the models of the papers,
//! setpoint profiles, the control laws and closed-loop simulation.
//!
//! No I/O, no threads, no clock: the same law object runs in the daemon's real-time loop,
//! in [`sim::simulate`] and in tests. A law's `step` never allocates.

mod error;

pub mod any_law;
pub mod fractional;
pub mod guard;
pub mod ident;
pub mod ismc;
pub mod law;
pub mod law_params;
pub mod lti;
pub mod models;
pub mod noise;
pub mod profile;
pub mod scan;
pub mod seed002_scan;
pub mod show;
pub mod sim;
pub mod sta;
pub mod stage;

pub use law::{Law, LawOutput, Setpoint};
