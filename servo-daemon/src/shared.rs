//! What the real-time loop and the control plane share, all lock-free: a mailbox of
//! validated requests into the loop (taken at a cycle boundary), an acknowledgement, and
//! telemetry atomics and histograms out of it.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

use control::law_params::{CheckedParams, LawParams};
use control::profile::MoveLimits;
use control::scan::ScanProfile;
use crossbeam_queue::ArrayQueue;
use ipc_types::{DurationStats, TraceSample};

/// Trace samples the queue holds (a second of a 20 kHz loop, several ms of a lockstep one).
pub const TRACE_QUEUE: usize = 1 << 15;

/// A request the control plane has validated, for the loop.
// By value: a boxed variant would allocate on one side of the mailbox and free on the loop's.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopRequest {
    /// Disabled → Enabled (refused without a good sample this cycle).
    Enable,
    /// → Disabled.
    Disable,
    /// A move from the current setpoint to `target_m` (refused unless Enabled and at rest).
    Move {
        /// Target, m.
        target_m: f64,
        /// Limits, checked.
        limits: MoveLimits,
    },
    /// A scan forth and back from the current setpoint (refused unless Enabled and at rest).
    Scan(ScanProfile),
    /// Faulted → Disabled.
    ResetFault,
    /// New parameters of the law, checked by [`crate::config::GainEnvelope::check_params`],
    /// under the version the control plane gave them; the loop keeps every state. Committed
    /// (`trial_until_ns` none) they are what a trial falls back to; on trial they are
    /// withdrawn at the first cycle that wakes at or after `trial_until_ns`, or when the
    /// guard trips.
    Gains {
        /// The law's parameters.
        gains: CheckedParams,
        /// Their version.
        version: u64,
        /// The trial's lease: CLOCK_MONOTONIC ns.
        trial_until_ns: Option<u64>,
    },
    /// Extends the trial in force to this CLOCK_MONOTONIC time, ns.
    Renew(u64),
    /// Ends the trial in force: back to the committed gains.
    Release,
    /// Only the reply: the gains in force.
    GetGains,
    /// Play the excitation the control plane wrote into [`Shared::excitation`]: `periods`
    /// periods of `period_samples` from this cycle (refused unless Enabled and at rest).
    Excite {
        /// Samples per period (at most the table's capacity, checked).
        period_samples: u64,
        /// Periods.
        periods: u64,
    },
}

/// What the loop did with a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ack {
    /// Done.
    Done,
    /// Enable refused: no good encoder sample.
    NoSample,
    /// Refused: the loop is Faulted (reset first).
    Faulted,
    /// Move refused: not Enabled.
    NotEnabled,
    /// Move refused: a move is in progress.
    Busy,
    /// Move refused by the profile generator from where the setpoint is now.
    MoveRefused,
    /// Reset refused: not Faulted.
    NotFaulted,
    /// Gains refused: they are another law's.
    NoGains,
    /// Renew or release refused: no trial in force (its lease lapsed, or the guard tripped).
    NoTrial,
}

/// The gains the law runs with, as the loop (their one owner) reports them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainsInForce {
    /// The law's parameters.
    pub params: LawParams,
    /// Version (0 = the configured ones).
    pub version: u64,
    /// First cycle computed with them.
    pub effective_cycle: u64,
    /// Version of the committed gains.
    pub committed_version: u64,
    /// On trial: the lease's end, CLOCK_MONOTONIC ns.
    pub trial_until_ns: Option<u64>,
}

/// The loop's answer to one request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReply {
    /// The request's sequence number.
    pub seq: u64,
    /// What the loop did.
    pub ack: Ack,
    /// The cycle it took effect at.
    pub cycle: u64,
    /// The gains in force after it.
    pub gains: GainsInForce,
}

/// Fine buckets of `FINE_NS` up to 1000 `FINE_NS`, then coarse buckets of 100 `FINE_NS` up to
/// 100 000 `FINE_NS`, then one overflow bucket. The default, 1 µs, covers 1 µs … 100 ms.
const FINE: usize = 1000;
const COARSE: usize = 990;
const BUCKETS: usize = FINE + COARSE + 1;

/// A histogram of durations that one thread records into and any thread reads, at a
/// resolution of `FINE_NS` nanoseconds.
pub struct Histogram<const FINE_NS: u64 = 1000> {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    sum_ns: AtomicU64,
    min_ns: AtomicU64,
    max_ns: AtomicU64,
}

impl<const FINE_NS: u64> Default for Histogram<FINE_NS> {
    fn default() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            min_ns: AtomicU64::new(u64::MAX),
            max_ns: AtomicU64::new(0),
        }
    }
}

impl<const FINE_NS: u64> Histogram<FINE_NS> {
    /// Records one duration (no allocation, no lock).
    #[inline]
    pub fn record(&self, ns: u64) {
        let fine_end = FINE as u64 * FINE_NS;
        let i = if ns < fine_end {
            (ns / FINE_NS) as usize
        } else {
            (FINE + ((ns - fine_end) / (100 * FINE_NS)) as usize).min(BUCKETS - 1)
        };
        self.buckets[i].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        self.min_ns.fetch_min(ns, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
    }

    fn bucket_upper_ns(i: usize) -> u64 {
        if i < FINE {
            (i as u64 + 1) * FINE_NS
        } else {
            (FINE as u64 + (i - FINE + 1) as u64 * 100) * FINE_NS
        }
    }

    /// The summary (percentiles at bucket resolution, capped by the exact maximum).
    pub fn stats(&self) -> DurationStats {
        let count = self.count.load(Ordering::Relaxed);
        if count == 0 {
            return DurationStats::default();
        }
        let max = self.max_ns.load(Ordering::Relaxed);
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        let pct = |p: f64| {
            let want = ((total as f64) * p).ceil().max(1.0) as u64;
            let mut acc = 0;
            for (i, c) in counts.iter().enumerate() {
                acc += c;
                if acc >= want {
                    return Self::bucket_upper_ns(i).min(max);
                }
            }
            max
        };
        DurationStats {
            count,
            min_ns: self.min_ns.load(Ordering::Relaxed),
            mean_ns: self.sum_ns.load(Ordering::Relaxed) / count,
            p50_ns: pct(0.5),
            p99_ns: pct(0.99),
            p999_ns: pct(0.999),
            max_ns: max,
        }
    }
}

/// Telemetry of the loop: written by the loop (relaxed stores), read by the control plane.
#[derive(Default)]
pub struct Telemetry {
    /// Current cycle.
    pub cycle: AtomicU64,
    /// Cycles run.
    pub cycles: AtomicU64,
    /// `ServoState`.
    pub state: AtomicU32,
    /// `FaultCause` of the last fault.
    pub last_fault: AtomicU32,
    /// Cycle of the last fault.
    pub fault_cycle: AtomicU64,
    /// The drive's error code of the last drive fault.
    pub fault_code: AtomicU32,
    /// Counters.
    pub overruns: AtomicU64,
    /// Cycles without a new sample.
    pub missed: AtomicU64,
    /// Stale samples.
    pub late: AtomicU64,
    /// Out-of-sequence samples.
    pub out_of_sequence: AtomicU64,
    /// Non-finite samples.
    pub non_finite: AtomicU64,
    /// Stale stream setpoints.
    pub stale_setpoints: AtomicU64,
    /// Version of the gains in force.
    pub gains_version: AtomicU64,
    /// Version of the committed gains.
    pub committed_version: AtomicU64,
    /// The gains in force are on trial.
    pub gains_trial: AtomicBool,
    /// Trials withdrawn.
    pub reverts: AtomicU64,
    /// `RevertCause` of the last withdrawal.
    pub last_revert: AtomicU32,
    /// Its cycle.
    pub revert_cycle: AtomicU64,
    /// The guard's measure that tripped it (f64 bits; NaN otherwise).
    pub revert_value: AtomicU64,
    /// κ and ε in force (f64 bits), for laws that have them.
    pub kappa: AtomicU64,
    /// ε.
    pub eps: AtomicU64,
    /// Trace samples dropped because the trace queue was full.
    pub trace_dropped: AtomicU64,
    /// Last position, error and command (f64 bits).
    pub position_m: AtomicU64,
    /// Tracking error.
    pub error_m: AtomicU64,
    /// Command.
    pub command_n: AtomicU64,
    /// A move is in progress.
    pub profile_active: AtomicBool,
    /// Wake-up latency.
    pub latency: Histogram,
    /// Compute time.
    pub compute: Histogram,
    /// From a sample's latch to its command being written.
    pub command_delay: Histogram,
    /// Commands written more than a period after their sample's latch.
    pub late_commands: AtomicU64,
    /// Lockstep only: from writing the command of an Enabled cycle to receiving the sample
    /// that answers it (the servo↔plant round trip), 10 ns resolution.
    pub round_trip: Histogram<10>,
    /// Lockstep only: from the wake-up of an Enabled cycle to the next wake-up (round trip
    /// plus law step), 10 ns resolution; its mean is the inverse of the lockstep throughput.
    pub lockstep_cycle: Histogram<10>,
    /// The loop thread's id (for tools that inspect it).
    pub loop_tid: AtomicU64,
}

impl Telemetry {
    /// The lockstep round trip and cycle time, in one line for the log.
    pub fn lockstep_summary(&self) -> String {
        let us = |ns: u64| ns as f64 / 1e3;
        let line = |d: DurationStats| {
            format!(
                "p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs, mean {:.3} µs",
                us(d.p50_ns),
                us(d.p99_ns),
                us(d.p999_ns),
                us(d.max_ns),
                us(d.mean_ns)
            )
        };
        let (rt, cycle) = (self.round_trip.stats(), self.lockstep_cycle.stats());
        format!(
            "{} enabled cycles: round trip (command written → answering sample received) {}; cycle (wake-up → wake-up) {}",
            rt.count,
            line(rt),
            line(cycle)
        )
    }
}

/// Everything shared.
pub struct Shared {
    /// Requests into the loop, with their sequence numbers.
    pub mailbox: ArrayQueue<(u64, LoopRequest)>,
    /// The loop's replies.
    pub replies: ArrayQueue<LoopReply>,
    /// Telemetry.
    pub tele: Telemetry,
    /// Trace samples from the loop to the trace thread.
    pub trace: ArrayQueue<TraceSample>,
    /// Set to stop the loop (signal or shutdown request).
    pub stop: &'static AtomicBool,
    /// The identification excitation's period, written by the control plane, read by the loop.
    pub excitation: std::sync::Arc<crate::excitation::ExcitationTable>,
}

impl Shared {
    /// Empty.
    pub fn new(stop: &'static AtomicBool) -> Self {
        Self {
            mailbox: ArrayQueue::new(16),
            replies: ArrayQueue::new(16),
            tele: Telemetry::default(),
            trace: ArrayQueue::new(TRACE_QUEUE),
            stop,
            excitation: std::sync::Arc::new(crate::excitation::ExcitationTable::full()),
        }
    }
}

/// Stores an f64 into an atomic.
#[inline]
pub fn store_f64(a: &AtomicU64, v: f64) {
    a.store(v.to_bits(), Ordering::Relaxed);
}

/// Loads an f64 from an atomic.
pub fn load_f64(a: &AtomicU64) -> f64 {
    f64::from_bits(a.load(Ordering::Relaxed))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_percentiles_fall_in_the_right_buckets() {
        let h: Histogram = Histogram::default();
        for i in 0..1000u64 {
            h.record(i * 1000 + 500);
        }
        h.record(5_000_000);
        let s = h.stats();
        assert_eq!(s.count, 1001);
        assert_eq!(s.min_ns, 500);
        assert_eq!(s.max_ns, 5_000_000);
        assert!((499_000..=501_000).contains(&s.p50_ns), "{s:?}");
        assert!((989_000..=991_000).contains(&s.p99_ns), "{s:?}");
    }

    #[test]
    fn a_finer_histogram_resolves_tens_of_nanoseconds() {
        let h = Histogram::<10>::default();
        for ns in [1_234, 1_236, 1_238, 50_000] {
            h.record(ns);
        }
        let s = h.stats();
        assert_eq!(s.p50_ns, 1_240, "{s:?}");
        assert_eq!(s.max_ns, 50_000);
        assert!((50_000..=51_000).contains(&s.p999_ns), "{s:?}");
    }
}
