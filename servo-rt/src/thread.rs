//! Real-time set-up of a process and its threads.
//!
//! - memory: `mlockall(MCL_CURRENT | MCL_FUTURE)` and a pre-faulted stack, so no page fault
//!   lands in a loop;
//! - a thread: pinned with `core_affinity`, SCHED_FIFO with `thread-priority`, timer slack
//!   1 ns (the default 50 µs slack is added to every wake-up under SCHED_OTHER).
//!
//! A refusal (no root, no RTPRIO limit) is reported, not fatal: each binary decides
//! (`--require-rt` on the daemon).

use thread_priority::unix::{
    RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
    thread_native_id,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

/// What a thread asks for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RtRequest {
    /// Core to pin to (none: not pinned).
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1-99 (none: SCHED_OTHER).
    pub priority: Option<u8>,
    /// Pre-fault this much stack, bytes (after `lock_memory`, so it stays resident).
    pub prefault_stack_bytes: usize,
}

/// What the real-time set-up achieved; each refusal is one readable reason.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct RtReport {
    /// What was refused.
    pub refused: Vec<String>,
}

impl RtReport {
    /// Everything was granted.
    pub fn ok(&self) -> bool {
        self.refused.is_empty()
    }

    /// Adds another report's refusals.
    pub fn merge(&mut self, other: RtReport) {
        self.refused.extend(other.refused);
    }

    /// The refusals in one line.
    pub fn reasons(&self) -> String {
        self.refused.join("; ")
    }
}

/// Locks all current and future memory of the process (once, before real-time threads start).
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
fn prefault_stack(bytes: usize) {
    const CHUNK: usize = 16 * 1024;
    fn touch(n: usize) {
        let mut buf = [0u8; CHUNK];
        std::hint::black_box(&mut buf);
        if n > CHUNK {
            touch(n - CHUNK);
        }
        std::hint::black_box(&buf);
    }
    if bytes > 0 {
        touch(bytes);
    }
}

/// Sets up the calling thread as `req` asks; returns what was refused.
pub fn setup_current(req: RtRequest) -> RtReport {
    let mut report = RtReport::default();
    // SAFETY: prctl with an integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    if let Some(cpu) = req.cpu {
        if !core_affinity::set_for_current(core_affinity::CoreId { id: cpu }) {
            report
                .refused
                .push(format!("pinning to core {cpu} refused"));
        }
    }
    if let Some(p) = req.priority {
        match ThreadPriorityValue::try_from(p) {
            Err(e) => report.refused.push(format!("priority {p}: {e}")),
            Ok(value) => {
                if let Err(e) = set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(value),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                ) {
                    report.refused.push(format!(
                        "SCHED_FIFO {p}: {e:?} (run as root or give the user an RTPRIO limit, see deploy/HOST.md)"
                    ));
                }
            }
        }
    }
    prefault_stack(req.prefault_stack_bytes);
    report
}

/// The kernel id of the calling thread.
pub fn gettid() -> u64 {
    // SAFETY: gettid has no arguments and cannot fail.
    unsafe { libc::gettid() as u64 }
}
