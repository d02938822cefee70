//! Real-time setup of the loop thread and the clock it runs on.
//!
//! - memory: `mlockall(MCL_CURRENT | MCL_FUTURE)` and a pre-faulted stack, so no page fault
//!   lands in the loop;
//! - the thread: pinned with `core_affinity`, SCHED_FIFO with `thread-priority`, timer slack
//!   1 ns (the default 50 µs slack would be added to every wake-up under SCHED_OTHER);
//! - the clock: absolute-time `clock_nanosleep` on CLOCK_MONOTONIC.

use thread_priority::unix::{
    RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
    thread_native_id,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

/// What the real-time setup achieved; each refusal is one readable reason.
#[derive(Debug, Default, Clone)]
pub struct RtReport {
    /// What was refused.
    pub refused: Vec<String>,
}

impl RtReport {
    /// Everything was granted.
    pub fn ok(&self) -> bool {
        self.refused.is_empty()
    }
}

/// Locks all current and future memory of the process (call once, before the loop thread
/// starts).
pub fn lock_memory(report: &mut RtReport) {
    // SAFETY: plain syscall with constant flags.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc != 0 {
        report
            .refused
            .push(format!("mlockall: {}", std::io::Error::last_os_error()));
    }
}

/// Touches `bytes` of stack so its pages are resident before the loop runs.
#[inline(never)]
pub fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(n: usize) {
        let mut buf = [0u8; CHUNK];
        std::hint::black_box(&mut buf);
        if n > CHUNK {
            touch(n - CHUNK);
        }
        std::hint::black_box(&buf);
    }
    touch(bytes);
}

/// Sets up the calling thread: pinned to `cpu`, SCHED_FIFO at `priority`, 1 ns timer slack.
pub fn setup_thread(cpu: Option<usize>, priority: Option<u8>, report: &mut RtReport) {
    // SAFETY: prctl with an integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    if let Some(cpu) = cpu {
        if !core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
            report
                .refused
                .push(format!("pinning to core {cpu} refused"));
        }
    }
    if let Some(p) = priority {
        let value = match ThreadPriorityValue::try_from(p) {
            Ok(v) => v,
            Err(e) => {
                report.refused.push(format!("priority {p}: {e}"));
                return;
            }
        };
        if let Err(e) = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(value),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        ) {
            report.refused.push(format!("SCHED_FIFO {p}: {e:?}"));
        }
    }
}

/// CLOCK_MONOTONIC now, ns (vDSO: no syscall).
#[inline]
pub fn now_ns() -> u64 {
    ipc_types::monotonic_ns()
}

/// Sleeps until the absolute CLOCK_MONOTONIC time `deadline_ns`.
#[inline]
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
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

/// The kernel id of the calling thread.
pub fn gettid() -> u64 {
    // SAFETY: gettid has no arguments and cannot fail.
    unsafe { libc::gettid() as u64 }
}
