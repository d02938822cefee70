//! CLOCK_MONOTONIC: the clock of every timestamp in the stack, and the sleeps on it.

/// CLOCK_MONOTONIC now, ns (vDSO: no syscall).
#[inline]
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn timespec(ns: u64) -> libc::timespec {
    libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    }
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns` (absolute, so a period
/// never drifts by the time spent computing; a signal restarts the sleep).
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = timespec(deadline_ns);
    loop {
        // SAFETY: absolute sleep with a valid timespec; EINTR restarts it.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// Sleeps `ns` on CLOCK_MONOTONIC (an interruption ends it early: callers poll).
#[inline]
pub fn sleep_for(ns: u64) {
    let ts = timespec(ns);
    // SAFETY: a relative sleep with a valid timespec.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, 0, &ts, std::ptr::null_mut()) };
}

/// Polls `ready` until it yields a value or `deadline_ns` passes: busy for the first
/// `spin_ns` after `start_ns` (a wake-up costs tens of µs on a VM), then sleeping `sleep_ns`
/// between polls. `stop` ends the wait early.
#[inline]
pub fn poll_until<T>(
    start_ns: u64,
    deadline_ns: u64,
    spin_ns: u64,
    sleep_ns: u64,
    stop: &std::sync::atomic::AtomicBool,
    mut ready: impl FnMut() -> Option<T>,
) -> Option<T> {
    loop {
        if let Some(v) = ready() {
            return Some(v);
        }
        let t = now_ns();
        if t >= deadline_ns || stop.load(std::sync::atomic::Ordering::Relaxed) {
            return None;
        }
        if t.saturating_sub(start_ns) >= spin_ns {
            sleep_for(sleep_ns.min(deadline_ns - t));
        } else {
            std::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    #[test]
    fn absolute_sleep_wakes_after_its_deadline() {
        let deadline = now_ns() + 2_000_000;
        sleep_until(deadline);
        assert!(now_ns() >= deadline);
    }

    #[test]
    fn polling_returns_the_value_or_gives_up_at_the_deadline() {
        let stop = AtomicBool::new(false);
        let t0 = now_ns();
        let mut n = 0;
        let got = poll_until(t0, t0 + 1_000_000_000, 0, 1000, &stop, || {
            n += 1;
            (n == 3).then_some(n)
        });
        assert_eq!(got, Some(3));
        let t0 = now_ns();
        let none: Option<()> = poll_until(t0, t0 + 1_000_000, 10_000, 100_000, &stop, || None);
        assert!(none.is_none());
        assert!(now_ns() >= t0 + 1_000_000);
    }
}
