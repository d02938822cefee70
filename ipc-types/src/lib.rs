//! The messages of the servo stack, their service names and the protocol version.
//!
//! Every message is a self-contained `#[repr(C)]` value that iceoryx2 moves through shared
//! memory without copying or serialising, and every one carries the cycle number it belongs
//! to and a CLOCK_MONOTONIC timestamp. Every process of a deployment uses these definitions
//! (a payload's identity across processes is its type name) and opens the services through
//! [`services`], which sets the capacities and checks the protocol version when the ports
//! connect: a peer built from another version is refused with [`IpcError::ProtocolMismatch`].

use iceoryx2::prelude::ZeroCopySend;

pub mod services;

pub use services::{IpcError, Topic};

/// Version of the wire protocol: bumped whenever a message or a service's meaning changes.
pub const PROTOCOL_VERSION: u32 = 2;

/// Longest axis name, bytes.
pub const MAX_AXIS_LEN: usize = 32;

/// Checks an axis name: 1-32 ASCII letters, digits, `-` or `_` (it becomes part of every
/// service name and of shared-memory file names).
pub fn validate_axis(axis: &str) -> Result<(), String> {
    if axis.is_empty() || axis.len() > MAX_AXIS_LEN {
        return Err(format!(
            "axis name must have 1 to {MAX_AXIS_LEN} characters, got {:?}",
            axis
        ));
    }
    if !axis
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        return Err(format!(
            "axis name may hold only letters, digits, '-' and '_', got {axis:?}"
        ));
    }
    Ok(())
}

/// Writes `s` into a fixed, NUL-padded byte field, cut at a character boundary if too long.
pub fn put_str(field: &mut [u8], s: &str) {
    field.fill(0);
    let mut n = s.len().min(field.len());
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&s.as_bytes()[..n]);
}

/// Reads a fixed, NUL-padded byte field written by [`put_str`].
pub fn get_str(field: &[u8]) -> &str {
    let n = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    match std::str::from_utf8(&field[..n]) {
        Ok(s) => s,
        Err(e) => std::str::from_utf8(&field[..e.valid_up_to()]).unwrap_or(""),
    }
}

/// Flags of an [`EncoderSample`].
pub mod encoder_flags {
    /// The plant applied its safe input (zero force) in the period before this sample
    /// because no command for that period arrived in time.
    pub const NO_COMMAND: u32 = 1;
}

/// A position sample of the plant, published once per cycle by the plant side (emulator or
/// I/O adapter). Sample k is the position at the start of cycle k.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct EncoderSample {
    /// The cycle this sample opens.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time at which the sample was taken, ns.
    pub timestamp_ns: u64,
    /// Measured position, m.
    pub position_m: f64,
    /// The force the plant applied during the previous cycle, N (diagnostics).
    pub applied_force_n: f64,
    /// [`encoder_flags`].
    pub flags: u32,
    /// Padding, zero.
    pub reserved: u32,
}

/// Flags of an [`ActuatorCommand`].
pub mod command_flags {
    /// The loop is Enabled and the force comes from the law.
    pub const ENABLED: u32 = 1;
    /// The force is the configured safe command (Disabled, Faulted, shutting down).
    pub const SAFE: u32 = 2;
    /// The sample of this cycle was missing or invalid: the previous force is held.
    pub const HOLD: u32 = 4;
}

/// The force for one cycle, published by the servo daemon in answer to encoder sample
/// `cycle`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ActuatorCommand {
    /// The cycle (encoder sample) this command answers.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time at which the command was published, ns.
    pub timestamp_ns: u64,
    /// Actuator force, N.
    pub force_n: f64,
    /// [`command_flags`].
    pub flags: u32,
    /// Padding, zero.
    pub reserved: u32,
}

/// One sample of an external setpoint stream (used when the daemon's setpoint source is
/// `stream`).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct SetpointSample {
    /// The cycle the publisher meant it for (informative: the daemon takes the newest).
    pub cycle: u64,
    /// CLOCK_MONOTONIC time of publication, ns: the staleness check uses it.
    pub timestamp_ns: u64,
    /// r, m.
    pub position_m: f64,
    /// dr/dt, m/s.
    pub velocity_mps: f64,
    /// d²r/dt², m/s².
    pub accel_mps2: f64,
}

/// Bits of [`TraceSample::flags`].
pub mod trace_flags {
    /// A profile (move) is being followed.
    pub const PROFILE_ACTIVE: u32 = 1;
    /// The setpoint came from the external stream.
    pub const EXTERNAL_SETPOINT: u32 = 2;
    /// This cycle's encoder sample was missing or invalid; the command was held.
    pub const BAD_SAMPLE: u32 = 4;
    /// The loop woke up after its deadline (realtime clock).
    pub const OVERRUN: u32 = 8;
}

/// Every signal of one cycle of the loop, published by the daemon each cycle.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct TraceSample {
    /// Cycle.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time of the command, ns.
    pub timestamp_ns: u64,
    /// Setpoint r, m.
    pub r_m: f64,
    /// Setpoint velocity, m/s.
    pub v_mps: f64,
    /// Setpoint acceleration, m/s².
    pub a_mps2: f64,
    /// Measured position y, m.
    pub y_m: f64,
    /// Error e = r − y, m.
    pub e_m: f64,
    /// The law's sliding variable.
    pub sliding: f64,
    /// Feedforward force, N.
    pub u_ff_n: f64,
    /// Linear feedback force, N.
    pub u_fb_n: f64,
    /// Switching force, N.
    pub u_sw_n: f64,
    /// The command sent, N.
    pub u_n: f64,
    /// Version of the gains in force (0 = the configured ones).
    pub gains_version: u64,
    /// Cycle at which the active profile started (`u64::MAX` if none).
    pub profile_start_cycle: u64,
    /// [`ServoState`] as a number.
    pub state: u32,
    /// [`trace_flags`].
    pub flags: u32,
}

impl TraceSample {
    /// Whether this record replaces `earlier` for one-record-per-cycle readers: a tick
    /// without a sample is traced (flagged `BAD_SAMPLE`) for the cycle it waited for, and
    /// that cycle is traced again when its late sample arrives and the law runs on it.
    pub fn supersedes(&self, earlier: &TraceSample) -> bool {
        self.cycle == earlier.cycle && earlier.flags & trace_flags::BAD_SAMPLE != 0
    }
}

/// The daemon's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ServoState {
    /// The safe command is output; the law does not run.
    Disabled = 0,
    /// The law runs.
    Enabled = 1,
    /// A watchdog or limit tripped: the safe command is output until a reset.
    Faulted = 2,
}

impl ServoState {
    /// From its number; unknown numbers read as Faulted.
    pub fn from_u32(v: u32) -> Self {
        match v {
            0 => Self::Disabled,
            1 => Self::Enabled,
            _ => Self::Faulted,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Disabled => "disabled",
            Self::Enabled => "enabled",
            Self::Faulted => "faulted",
        }
    }
}

/// Why the daemon faulted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultCause {
    /// No fault.
    None = 0,
    /// Encoder samples did not arrive.
    MissingSamples = 1,
    /// Encoder samples arrived too old.
    StaleSamples = 2,
    /// Encoder samples had the wrong cycle number.
    OutOfSequence = 3,
    /// Encoder samples were NaN or infinite.
    NonFiniteSample = 4,
    /// The measured position left the allowed range.
    PositionLimit = 5,
    /// The tracking error exceeded its limit.
    ErrorLimit = 6,
    /// The law asked for more force than allowed.
    CommandLimit = 7,
    /// The law's output was NaN or infinite.
    NonFiniteCommand = 8,
    /// The external setpoint stream stopped or went stale.
    StaleSetpoint = 9,
}

impl FaultCause {
    /// From its number.
    pub fn from_u32(v: u32) -> Self {
        match v {
            1 => Self::MissingSamples,
            2 => Self::StaleSamples,
            3 => Self::OutOfSequence,
            4 => Self::NonFiniteSample,
            5 => Self::PositionLimit,
            6 => Self::ErrorLimit,
            7 => Self::CommandLimit,
            8 => Self::NonFiniteCommand,
            9 => Self::StaleSetpoint,
            _ => Self::None,
        }
    }

    /// A short name for status lines.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::MissingSamples => "missing encoder samples",
            Self::StaleSamples => "stale encoder samples",
            Self::OutOfSequence => "out-of-sequence encoder samples",
            Self::NonFiniteSample => "non-finite encoder samples",
            Self::PositionLimit => "position limit",
            Self::ErrorLimit => "tracking error limit",
            Self::CommandLimit => "command limit",
            Self::NonFiniteCommand => "non-finite command",
            Self::StaleSetpoint => "stale external setpoint",
        }
    }
}

/// Summary of a histogram of durations, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct DurationStats {
    /// Number of observations.
    pub count: u64,
    /// Smallest, ns.
    pub min_ns: u64,
    /// Mean, ns.
    pub mean_ns: u64,
    /// Median, ns.
    pub p50_ns: u64,
    /// 99th percentile, ns.
    pub p99_ns: u64,
    /// 99.9th percentile, ns.
    pub p999_ns: u64,
    /// Largest, ns.
    pub max_ns: u64,
}

/// The daemon's status, published at about 10 Hz by its control plane.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct StatusSample {
    /// The loop's cycle when the status was taken.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time, ns.
    pub timestamp_ns: u64,
    /// [`PROTOCOL_VERSION`] of the daemon.
    pub protocol: u32,
    /// [`ServoState`].
    pub state: u32,
    /// [`FaultCause`] of the last fault (kept after a reset, for the record).
    pub last_fault: u32,
    /// 1 if the fault is active (state Faulted).
    pub fault_active: u32,
    /// Cycle at which the last fault tripped.
    pub fault_cycle: u64,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// Version of the gains in force.
    pub gains_version: u64,
    /// Cycles run since start.
    pub cycles: u64,
    /// Wake-ups after the deadline (realtime clock), each followed by a resynchronisation.
    pub overruns: u64,
    /// Cycles without a new encoder sample.
    pub missed_samples: u64,
    /// Samples older than the age limit.
    pub late_samples: u64,
    /// Samples with the wrong cycle number.
    pub out_of_sequence: u64,
    /// Samples that were NaN or infinite.
    pub non_finite: u64,
    /// Cycles with a stale external setpoint.
    pub stale_setpoints: u64,
    /// Trace samples the loop could not queue because the trace thread fell behind: lost
    /// before any subscriber could see them.
    pub trace_dropped: u64,
    /// Heap allocations made by the loop thread since the loop started (should stay 0).
    pub loop_allocations: u64,
    /// Wake-up latency: actual wake-up minus the deadline (realtime clock) or sample arrival
    /// to wake-up (lockstep).
    pub latency: DurationStats,
    /// Compute time from wake-up to the command being published.
    pub compute: DurationStats,
    /// Last measured position, m.
    pub position_m: f64,
    /// Last tracking error, m.
    pub error_m: f64,
    /// Last command, N.
    pub command_n: f64,
    /// 1 if the loop thread got SCHED_FIFO, its core and locked memory.
    pub realtime_ok: u32,
    /// 0 realtime, 1 lockstep.
    pub clock: u32,
    /// The law's name, NUL-padded.
    pub law: [u8; 32],
    /// Detail of the last fault, NUL-padded text.
    pub fault_detail: [u8; 96],
}

/// What a control request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RequestKind {
    /// Report the state (the reply carries it).
    Status = 0,
    /// Disabled → Enabled.
    Enable = 1,
    /// Enabled → Disabled.
    Disable = 2,
    /// Start a move to `target_m` with the named profile.
    Move = 3,
    /// Faulted → Disabled.
    ResetFault = 4,
    /// Output the safe command and exit.
    Shutdown = 5,
}

impl RequestKind {
    /// From its number.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Status,
            1 => Self::Enable,
            2 => Self::Disable,
            3 => Self::Move,
            4 => Self::ResetFault,
            5 => Self::Shutdown,
            _ => return None,
        })
    }
}

/// A request to the daemon's control service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ControlRequest {
    /// Always 0 (requests are not tied to a cycle).
    pub cycle: u64,
    /// CLOCK_MONOTONIC time of the request, ns.
    pub timestamp_ns: u64,
    /// The client's [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// [`RequestKind`].
    pub kind: u32,
    /// Move target, m.
    pub target_m: f64,
    /// Name of the move profile (empty: the daemon's default), NUL-padded.
    pub profile: [u8; 32],
}

impl ControlRequest {
    /// A request of `kind`.
    pub fn new(kind: RequestKind) -> Self {
        Self {
            cycle: 0,
            timestamp_ns: 0,
            protocol: PROTOCOL_VERSION,
            kind: kind as u32,
            target_m: 0.0,
            profile: [0; 32],
        }
    }
}

/// The daemon's answer to a [`ControlRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ControlReply {
    /// The loop's cycle when the request took effect (or was refused).
    pub cycle: u64,
    /// CLOCK_MONOTONIC time, ns.
    pub timestamp_ns: u64,
    /// The daemon's [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// 1 accepted, 0 refused.
    pub accepted: u32,
    /// [`ServoState`] after the request.
    pub state: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// For a move: the cycle at which it starts (`u64::MAX` otherwise).
    pub start_cycle: u64,
    /// What happened, NUL-padded text.
    pub message: [u8; 120],
}

/// What a gains request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum GainsOp {
    /// Report the gains in force.
    Get = 0,
    /// Replace them at the next cycle boundary.
    Set = 1,
}

/// A request to the daemon's gains service (the ISMC gains κ, ε).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct GainsRequest {
    /// Always 0 (requests are not tied to a cycle).
    pub cycle: u64,
    /// CLOCK_MONOTONIC time of the request, ns.
    pub timestamp_ns: u64,
    /// The client's [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// [`GainsOp`].
    pub op: u32,
    /// κ, N (for a set).
    pub kappa: f64,
    /// ε, m/s (for a set).
    pub eps: f64,
}

impl GainsRequest {
    /// A request to read the gains.
    pub fn get() -> Self {
        Self {
            cycle: 0,
            timestamp_ns: monotonic_ns(),
            protocol: PROTOCOL_VERSION,
            op: GainsOp::Get as u32,
            kappa: 0.0,
            eps: 0.0,
        }
    }

    /// A request to set κ and ε.
    pub fn set(kappa: f64, eps: f64) -> Self {
        Self {
            op: GainsOp::Set as u32,
            kappa,
            eps,
            ..Self::get()
        }
    }
}

/// The daemon's answer to a [`GainsRequest`]: the gains in force after it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct GainsReply {
    /// The loop's cycle when the reply was made.
    pub cycle: u64,
    /// CLOCK_MONOTONIC time, ns.
    pub timestamp_ns: u64,
    /// The daemon's [`PROTOCOL_VERSION`].
    pub protocol: u32,
    /// 1 accepted, 0 refused (the gains in force are unchanged).
    pub accepted: u32,
    /// Version of the gains in force (0 = the configured ones); every trace sample carries
    /// the version it was computed with.
    pub version: u64,
    /// First cycle computed with this version.
    pub effective_cycle: u64,
    /// κ in force, N.
    pub kappa: f64,
    /// ε in force, m/s.
    pub eps: f64,
    /// What happened (the reason of a refusal), NUL-padded text.
    pub message: [u8; 120],
}

/// CLOCK_MONOTONIC now, ns: the clock of every timestamp.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc_timespec();
    // SAFETY: clock_gettime writes a timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { clock_gettime(1, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

fn libc_timespec() -> Timespec {
    Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    }
}

unsafe extern "C" {
    fn clock_gettime(clk: i32, ts: *mut Timespec) -> i32;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_strings_round_trip_and_cut_at_char_boundaries() {
        let mut f = [0u8; 5];
        put_str(&mut f, "abc");
        assert_eq!(get_str(&f), "abc");
        put_str(&mut f, "abcdé");
        assert_eq!(get_str(&f), "abcd");
    }

    #[test]
    fn axis_names_are_checked() {
        assert!(validate_axis("x-1_a").is_ok());
        assert!(validate_axis("").is_err());
        assert!(validate_axis("a/b").is_err());
    }

    #[test]
    fn messages_are_fixed_size_and_padding_free() {
        assert_eq!(std::mem::size_of::<EncoderSample>(), 40);
        assert_eq!(std::mem::size_of::<ActuatorCommand>(), 32);
        assert_eq!(std::mem::size_of::<TraceSample>(), 120);
    }
}

/// SIGINT/SIGTERM handling shared by the binaries: a flag the loops poll.
///
/// Every node is created with iceoryx2's own handlers off ([`services::node`]), so the
/// binaries decide what a termination request means (the daemon outputs its safe command
/// first).
pub mod signals {
    use std::sync::atomic::{AtomicBool, Ordering};

    static TERMINATE: AtomicBool = AtomicBool::new(false);

    extern "C" fn on_signal(_sig: i32) {
        // Only an atomic store: async-signal-safe.
        TERMINATE.store(true, Ordering::SeqCst);
    }

    unsafe extern "C" {
        fn signal(signum: i32, handler: usize) -> usize;
    }

    /// Installs the handler for SIGINT (2) and SIGTERM (15) and returns the flag it sets.
    pub fn install() -> &'static AtomicBool {
        let handler = on_signal as extern "C" fn(i32) as usize;
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe {
            signal(2, handler);
            signal(15, handler);
        }
        &TERMINATE
    }

    /// The flag, for code that did not install it.
    pub fn flag() -> &'static AtomicBool {
        &TERMINATE
    }
}

/// One line for a config error: `file:line: "the line": reason`, from the byte offset a
/// parser reported (the binaries' TOML errors go through this).
pub fn located_error(file: &str, text: &str, offset: Option<usize>, reason: &str) -> String {
    let reason = reason.replace('\n', " ");
    match offset {
        Some(at) => {
            let line = text[..at.min(text.len())].matches('\n').count() + 1;
            let src = text.lines().nth(line - 1).unwrap_or("").trim();
            format!("{file}:{line}: {src:?}: {}", reason.trim())
        }
        None => format!("{file}: {}", reason.trim()),
    }
}
