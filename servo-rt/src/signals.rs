//! SIGINT/SIGTERM handling shared by the binaries: a flag the loops poll.
//!
//! Every node is created with iceoryx2's own handlers off, so the binaries decide what a
//! termination request means (the daemon outputs its safe command first).

use std::sync::atomic::{AtomicBool, Ordering};

static TERMINATE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    TERMINATE.store(true, Ordering::SeqCst);
}

/// Installs the handler for SIGINT and SIGTERM (with `sigaction`, SA_RESTART so a blocking
/// call is not cut short) and returns the flag it sets.
pub fn install() -> &'static AtomicBool {
    // SAFETY: a zeroed sigaction is a valid "no flags, empty mask" value; the handler only
    // stores to an atomic, which is async-signal-safe.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        sa.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGINT, &sa, std::ptr::null_mut());
        libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
    }
    &TERMINATE
}

/// The flag, for code that did not install it.
pub fn flag() -> &'static AtomicBool {
    &TERMINATE
}
