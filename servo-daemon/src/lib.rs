//! The servo daemon as a library: its configuration, the real-time loop, the control plane
//! and what they share. `main.rs` wires them into a process; the tuner reads the daemon's
//! config through [`config`], and tests drive the state machine of [`servo_loop`] directly.

pub mod config;
pub mod control_plane;
pub mod excitation;
pub mod gains_service;
pub mod gains_store;
pub mod notify;
pub mod ports;
pub mod servo_loop;
pub mod shared;
pub mod trace;
