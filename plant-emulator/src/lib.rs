//! The plant side of a servo axis: the I/O adapter contract ([`adapter`]) and the emulated
//! hardware behind it ([`emulated`]). A hardware adapter implements [`adapter::Hardware`]
//! for its amplifier and encoder and runs the same [`adapter::run`].

pub mod adapter;
pub mod config;
pub mod emulated;
