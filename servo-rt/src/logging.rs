//! Logging set-up of every binary: plain lines on stderr, which a terminal shows and
//! journald stores (systemd adds the time), filtered by `RUST_LOG` (default `info`).

use std::process::ExitCode;

/// Installs the subscriber (once, first thing in `main`).
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_env_filter(filter)
        .init();
}

/// The end of a binary's `main`: an error as one `error!` line (the person reads what went
/// wrong, not a backtrace), and the exit code.
pub fn exit_code(result: Result<(), String>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{e}");
            ExitCode::FAILURE
        }
    }
}
