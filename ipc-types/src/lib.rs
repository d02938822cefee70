//! The messages of the servo stack, their service names and the protocol version.
//!
//! Every message is a self-contained `#[repr(C)]` value that iceoryx2 moves through shared
//! memory without copying or serialising, and every one carries the cycle number it belongs
//! to and a CLOCK_MONOTONIC timestamp. Every process of a deployment uses these definitions
//! (a payload's identity across processes is its type name) and opens the services through
//! [`services`], which sets the capacities and checks the protocol version when the ports
//! connect: a peer built from another version is refused with [`IpcError::ProtocolMismatch`].

use iceoryx2::prelude::ZeroCopySend;

#[macro_use]
mod wire_enum;
pub mod services;

pub use wire_enum::UnknownValue;

pub use services::{AxisPorts, IpcError, Topic};

/// Version of the wire protocol: bumped whenever a message or a service's meaning changes.
pub const PROTOCOL_VERSION: u32 = 9;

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
    if s.len() <= field.len() {
        field[..s.len()].copy_from_slice(s.as_bytes());
        return;
    }
    // Cut: say so with a trailing "…", so a reader knows to look for the rest.
    let mut n = field.len() - CUT.len();
    while !s.is_char_boundary(n) {
        n -= 1;
    }
    field[..n].copy_from_slice(&s.as_bytes()[..n]);
    field[n..n + CUT.len()].copy_from_slice(CUT.as_bytes());
}

/// What [`put_str`] ends a cut text with.
pub const CUT: &str = "…";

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
    /// The drive reports a fault; [`EncoderSample::reserved`](super::EncoderSample) holds
    /// its error code (CiA 402 0x603F). The loop faults at once.
    pub const DRIVE_FAULT: u32 = 2;
    /// The fieldbus did not bring this sample (lost frame, wrong working counter, a
    /// SubDevice out of Op): the position is the last good one. A bad cycle for the loop.
    pub const BUS_FAULT: u32 = 4;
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
    /// With [`encoder_flags::DRIVE_FAULT`]: the drive's error code (0x603F); else zero.
    pub reserved: u32,
}

impl EncoderSample {
    /// The drive's error code, if the sample reports a drive fault.
    pub fn drive_fault(&self) -> Option<u16> {
        (self.flags & encoder_flags::DRIVE_FAULT != 0).then_some(self.reserved as u16)
    }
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
    /// The loop never saw this cycle: the plant's next sample was already there when it
    /// read. The law was stepped on the position interpolated to it; no command went out
    /// (the plant held the last one).
    pub const MISSED: u32 = 16;
    /// The gains in force are on trial: provisional, held under a tuner's lease.
    pub const TRIAL: u32 = 32;
    /// The first cycle back on the committed gains after a trial was withdrawn (its lease
    /// lapsed, its tuner released it, or the guard tripped: the status says which).
    pub const REVERTED: u32 = 64;
    /// An identification excitation is added to the command this cycle
    /// ([`TraceSample::u_exc_n`](super::TraceSample)). A high bit, clear of the others.
    pub const EXCITING: u32 = 1 << 8;
}

/// Every signal of one cycle of the loop, published by the daemon each cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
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
    /// From the sample's latch (its stamp) to the loop's wake-up, ns (saturating; 0 without
    /// a sample).
    pub wake_ns: u32,
    /// From the sample's latch to the command being written, ns: the delay d_k the plant
    /// side feels the command with (saturating; 0 when no command went out).
    pub command_delay_ns: u32,
    /// The identification excitation in the command, N (0 when none runs): `u_n` is the
    /// law's u_ff + u_fb + u_sw plus this.
    pub u_exc_n: f64,
}

impl TraceSample {
    /// Whether this record replaces `earlier` for one-record-per-cycle readers: a tick
    /// without a sample is traced (flagged `BAD_SAMPLE`) for the cycle it waited for, and
    /// that cycle is traced again when its late sample arrives and the law runs on it.
    pub fn supersedes(&self, earlier: &TraceSample) -> bool {
        self.cycle == earlier.cycle && earlier.flags & trace_flags::BAD_SAMPLE != 0
    }
}

wire_enum! {
    /// The daemon's state.
    pub enum ServoState {
        /// The safe command is output; the law does not run.
        Disabled = 0 => "disabled",
        /// The law runs.
        Enabled = 1 => "enabled",
        /// A watchdog or limit tripped: the safe command is output until a reset.
        Faulted = 2 => "faulted",
    }
}

wire_enum! {
    /// Why the daemon faulted.
    pub enum FaultCause {
        /// No fault.
        None = 0 => "none",
        /// Encoder samples did not arrive.
        MissingSamples = 1 => "missing encoder samples",
        /// Encoder samples arrived too old.
        StaleSamples = 2 => "stale encoder samples",
        /// Encoder samples had the wrong cycle number.
        OutOfSequence = 3 => "out-of-sequence encoder samples",
        /// Encoder samples were NaN or infinite.
        NonFiniteSample = 4 => "non-finite encoder samples",
        /// The measured position left the allowed range.
        PositionLimit = 5 => "position limit",
        /// The tracking error exceeded its limit.
        ErrorLimit = 6 => "tracking error limit",
        /// The law asked for more force than allowed.
        CommandLimit = 7 => "command limit",
        /// The law's output was NaN or infinite.
        NonFiniteCommand = 8 => "non-finite command",
        /// The external setpoint stream stopped or went stale.
        StaleSetpoint = 9 => "stale external setpoint",
        /// The drive reported a fault (its error code is in the status's fault detail).
        DriveFault = 10 => "drive fault",
        /// The plant side's fieldbus stopped bringing samples (lost frames, wrong working
        /// counter, a SubDevice out of Op).
        BusFault = 11 => "fieldbus fault",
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
    /// Version of the committed gains (the ones a trial falls back to, and a restart loads).
    pub committed_version: u64,
    /// Trials withdrawn since start (lease lapsed, released, guard).
    pub reverts: u64,
    /// Cycle of the last withdrawal.
    pub revert_cycle: u64,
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
    /// Wake-up latency: actual wake-up minus the tick (own timer), or the sample's latch to
    /// the wake-up (following the plant, lockstep).
    pub latency: DurationStats,
    /// Compute time from wake-up to the command being published.
    pub compute: DurationStats,
    /// From a sample's latch to its command being written (the delay the plant feels).
    pub command_delay: DurationStats,
    /// Commands written more than a period after their sample's latch: late, applied by
    /// the plant one period on.
    pub late_commands: u64,
    /// Last measured position, m.
    pub position_m: f64,
    /// Last tracking error, m.
    pub error_m: f64,
    /// Last command, N.
    pub command_n: f64,
    /// 1 if the loop thread got SCHED_FIFO, its core and locked memory.
    pub realtime_ok: u32,
    /// [`ClockKind`] of the loop.
    pub clock: u32,
    /// 1 while the gains in force are past the κ/ε stability bound (set with an override).
    pub gains_past_limit: u32,
    /// 1 while the gains in force are on trial under a lease.
    pub gains_trial: u32,
    /// [`LawKind`] of the law that runs.
    pub law: u32,
    /// [`LawMode`] of ISMC (`None` for the other laws).
    pub law_mode: u32,
    /// [`RevertCause`] of the last withdrawal of trial gains.
    pub last_revert: u32,
    /// Zero.
    pub reserved: u32,
    /// Detail of the last fault, NUL-padded text.
    pub fault_detail: [u8; 96],
}

wire_enum! {
    /// Why trial gains were withdrawn and the committed ones restored.
    pub enum RevertCause {
        /// None yet.
        None = 0 => "none",
        /// The tuner did not renew its lease in time (killed, stopped, or the host stalled).
        LeaseLapsed = 1 => "lease lapsed",
        /// The tuner ended its trial.
        Released = 2 => "released",
        /// The guard: the tracking error left the guard band.
        GuardError = 3 => "guard: error band",
        /// The guard: the switching force chattered.
        GuardChatter = 4 => "guard: chatter",
    }
}

wire_enum! {
    /// What paces the loop, on its status.
    pub enum ClockKind {
        /// Its own absolute-time timer (I/O that the loop polls).
        Timer = 0 => "timer",
        /// Each sample, as fast as the plant answers (bit-identical runs).
        Lockstep = 1 => "lockstep",
        /// The plant's samples: the plant side owns the clock (hardware's way).
        Plant = 2 => "plant",
    }
}

wire_enum! {
    /// The law a daemon runs, on its status.
    pub enum LawKind {
        /// Integral sliding mode control (seed 000).
        Ismc = 1 => "ismc",
        /// Constant-gain super-twisting (seed 002).
        Cgsta = 2 => "cgsta",
        /// Linear variable-gain super-twisting (seed 002).
        Lvgsta = 3 => "lvgsta",
        /// Fractional constant-gain super-twisting (seed 002).
        Fcgsta = 4 => "fcgsta",
        /// Practical fractional variable-gain super-twisting (seed 002).
        Pfvsta = 5 => "pfvsta",
        /// PFVSTA without the feedforward (seed 002).
        Ifvsta = 6 => "ifvsta",
        /// Variable-gain PID (seed 002).
        Vgpid = 7 => "vgpid",
    }
}

wire_enum! {
    /// The switching part of ISMC that runs (seed 000, Fig. 6), on the status.
    pub enum LawMode {
        /// Not ISMC.
        None = 0 => "none",
        /// Switching off: the loop-shaped PD alone.
        Pd = 1 => "pd",
        /// κσ/ε everywhere.
        Pid = 2 => "pid",
        /// The saturated integrator.
        Smc = 3 => "smc",
    }
}

/// The law as people write it: `ismc-smc`, `pfvsta`.
pub fn law_name(kind: LawKind, mode: LawMode) -> String {
    match mode {
        LawMode::None => kind.name().to_string(),
        m => format!("{kind}-{m}"),
    }
}

impl StatusSample {
    /// The law that runs and its mode.
    pub fn law(&self) -> Result<(LawKind, LawMode), UnknownValue> {
        Ok((
            LawKind::try_from(self.law)?,
            LawMode::try_from(self.law_mode)?,
        ))
    }

    /// [`law_name`] of the law that runs; `unknown` for numbers of another build.
    pub fn law_name(&self) -> String {
        self.law()
            .map_or_else(|_| "unknown".into(), |(k, m)| law_name(k, m))
    }
}

wire_enum! {
    /// What a control request asks for.
    pub enum RequestKind {
        /// Report the state (the reply carries it).
        Status = 0 => "status",
        /// Disabled → Enabled.
        Enable = 1 => "enable",
        /// Enabled → Disabled.
        Disable = 2 => "disable",
        /// Start a move to `target_m` with the named profile.
        Move = 3 => "move",
        /// Faulted → Disabled.
        ResetFault = 4 => "reset",
        /// Output the safe command and exit.
        Shutdown = 5 => "shutdown",
        /// Run the named scan of the daemon's config, forth and back from the setpoint.
        Scan = 6 => "scan",
        /// Add the multisine of [`ControlRequest::excitation`] to the command (Enabled, at
        /// rest, within the config's `[excitation]` envelope).
        Identify = 16 => "identify",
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
    /// For [`RequestKind::Identify`]: the excitation (zero otherwise).
    pub excitation: ExcitationRequest,
}

wire_enum! {
    /// The phases of an identification's multisine (`control::ident::Phases`).
    pub enum ExcitationSignal {
        /// Random phases from the request's seed.
        Multisine = 0 => "multisine",
        /// Schroeder phases: a linear sweep through the band once per period.
        Sweep = 1 => "sweep",
    }
}

/// The multisine an identification asks for (`control::ident::MultisineSpec` on the wire):
/// a flat spectrum on the DFT lines of `period_samples` between the two frequencies, random
/// phases from `seed` or a sweep (`signal`), `peak_n` the largest force, `periods` periods.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ExcitationRequest {
    /// Lowest frequency, Hz.
    pub f_lo_hz: f64,
    /// Highest frequency, Hz.
    pub f_hi_hz: f64,
    /// Peak force, N.
    pub peak_n: f64,
    /// Seed of the phases.
    pub seed: u64,
    /// Samples per period.
    pub period_samples: u32,
    /// Periods to play.
    pub periods: u32,
    /// An [`ExcitationSignal`].
    pub signal: u32,
    /// Zero.
    pub reserved: u32,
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
            excitation: ExcitationRequest::default(),
        }
    }
}

wire_enum! {
    /// Why the daemon refused a control request.
    pub enum Refusal {
        /// Accepted.
        None = 0 => "none",
        /// Enable: no good encoder sample at that cycle (a host stall, or no plant): worth
        /// asking again.
        NoSample = 1 => "no good encoder sample",
        /// The axis is Faulted: reset first.
        Faulted = 2 => "faulted",
        /// A move, scan or excitation needs the axis Enabled.
        NotEnabled = 3 => "not enabled",
        /// A move, scan or excitation is in progress.
        Busy = 4 => "busy",
        /// The profile, the position limit or the excitation table cannot do what was asked
        /// from where the axis is.
        Unreachable = 5 => "unreachable",
        /// A reset of an axis that is not Faulted.
        NotFaulted = 6 => "not faulted",
        /// The request itself is wrong (a target, profile, scan or excitation the daemon's
        /// config does not allow, an unknown kind).
        Invalid = 7 => "invalid request",
        /// The loop did not take the request (its mailbox full, or not within 2 s).
        LoopUnavailable = 8 => "loop unavailable",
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
    /// Why it was refused, a [`Refusal`] ([`Refusal::None`] if accepted): for a client that
    /// acts on it; `message` says it to a person.
    pub refusal: u32,
    /// For a move: the cycle at which it starts (`u64::MAX` otherwise).
    pub start_cycle: u64,
    /// What happened, NUL-padded text.
    pub message: [u8; 120],
}

/// The most parameters a law has on the wire (PFVSTA's eight).
pub const MAX_PARAMS: usize = 8;

/// A law's parameters by name: `count` values, named in order by the comma-separated
/// `names` (names rather than places, so that a client needs no table of a law's gains and
/// a mistyped one is refused by the law that owns the names).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct ParamSet {
    /// The [`LawKind`] they are of (0: none stated; a request's are the daemon's law's).
    pub law: u32,
    /// Values given.
    pub count: u32,
    /// The values, in the order of `names`.
    pub values: [f64; MAX_PARAMS],
    /// The names, comma-separated, NUL-padded.
    pub names: [u8; 128],
}

impl ParamSet {
    /// No parameters.
    pub const EMPTY: Self = Self {
        law: 0,
        count: 0,
        values: [0.0; MAX_PARAMS],
        names: [0; 128],
    };

    /// The set of `pairs` of law `law` (0: none stated).
    pub fn of<'a>(
        law: u32,
        pairs: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<Self, String> {
        let mut set = Self { law, ..Self::EMPTY };
        let mut text = String::new();
        for (name, value) in pairs {
            if name.is_empty()
                || name.len() > 31
                || !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
            {
                return Err(format!(
                    "{name:?} is not a parameter name (1-31 letters, digits, '_')"
                ));
            }
            if set.count as usize == MAX_PARAMS || text.len() + name.len() + 1 > set.names.len() {
                return Err(format!(
                    "more parameters than a request holds ({MAX_PARAMS})"
                ));
            }
            if !text.is_empty() {
                text.push(',');
            }
            text.push_str(name);
            set.values[set.count as usize] = value;
            set.count += 1;
        }
        put_str(&mut set.names, &text);
        Ok(set)
    }

    /// Name and value of each parameter.
    pub fn iter(&self) -> impl Iterator<Item = (&str, f64)> {
        get_str(&self.names)
            .split(',')
            .filter(|n| !n.is_empty())
            .zip(self.values.iter().copied())
            .take(self.count as usize)
    }

    /// The value of `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }
}

wire_enum! {
    /// What a gains request asks for.
    pub enum GainsOp {
        /// Report the gains in force.
        Get = 0 => "get",
        /// Commit parameters: in force at the next cycle boundary, persisted, in the history.
        Set = 1 => "set",
        /// Put parameters on trial for `lease_ms`: provisional, withdrawn unless renewed.
        Try = 2 => "try",
        /// Extend the trial in force by `lease_ms` from now.
        Renew = 3 => "renew",
        /// End the trial in force: back to the committed gains.
        Release = 4 => "release",
        /// Offer parameters with the cost a tuning session measured, for a later `Commit`.
        Offer = 5 => "offer",
        /// Commit the gains last offered.
        Commit = 6 => "commit",
        /// Commit again the gains of history version `version` (0: the commit before the
        /// last).
        Rollback = 7 => "rollback",
        /// Report history entry number `version` (0 = the oldest) and how many there are.
        History = 8 => "history",
    }
}

/// A request to the daemon's gains service: the named parameters of its law.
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
    /// The parameters to change by name (set, try, offer); the others keep the values in
    /// force.
    pub params: ParamSet,
    /// [`gains_flags`].
    pub flags: u32,
    /// The lease of a try or a renewal, ms.
    pub lease_ms: u32,
    /// J the gains were measured at, m² (offer; NaN: none).
    pub cost: f64,
    /// Rollback: the version to go back to; history: the entry's index.
    pub version: u64,
    /// Who asks (for the history), NUL-padded.
    pub tool: [u8; 48],
}

/// Flags of a [`GainsRequest`].
pub mod gains_flags {
    /// Take the gains even past the κ/ε stability bound of the daemon's envelope (the
    /// status then says so).
    pub const PAST_STABILITY_LIMIT: u32 = 1;
}

impl GainsRequest {
    /// A request to read the gains, from `tool`.
    pub fn get() -> Self {
        Self {
            cycle: 0,
            timestamp_ns: servo_rt::now_ns(),
            protocol: PROTOCOL_VERSION,
            op: GainsOp::Get as u32,
            params: ParamSet::EMPTY,
            flags: 0,
            lease_ms: 0,
            cost: f64::NAN,
            version: 0,
            tool: [0; 48],
        }
    }

    /// A request of `op` with `params`.
    pub fn with_params(op: GainsOp, params: ParamSet) -> Self {
        Self {
            op: op as u32,
            params,
            ..Self::get()
        }
    }

    /// A request of `op` without gains.
    pub fn of(op: GainsOp) -> Self {
        Self {
            op: op as u32,
            ..Self::get()
        }
    }

    /// To commit `params`.
    pub fn set(params: ParamSet) -> Self {
        Self::with_params(GainsOp::Set, params)
    }

    /// To put `params` on trial for `lease_ms`.
    pub fn trial(params: ParamSet, lease_ms: u32) -> Self {
        Self {
            lease_ms,
            ..Self::with_params(GainsOp::Try, params)
        }
    }

    /// To extend the trial by `lease_ms` from now.
    pub fn renew(lease_ms: u32) -> Self {
        Self {
            lease_ms,
            ..Self::of(GainsOp::Renew)
        }
    }

    /// Names the tool that asks (for the history).
    pub fn by(mut self, tool: &str) -> Self {
        put_str(&mut self.tool, tool);
        self
    }
}

/// One commit of the gains history.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
pub struct GainsRecord {
    /// The version the gains ran under.
    pub version: u64,
    /// The law's parameters.
    pub params: ParamSet,
    /// J a tuning session measured them at, m² (NaN: none).
    pub cost: f64,
    /// When they were committed, ns since the Unix epoch.
    pub unix_time_ns: u64,
    /// 1 if committed past the κ/ε stability bound (with the override).
    pub past_limit: u32,
    /// Zero.
    pub reserved: u32,
    /// Who committed them, NUL-padded.
    pub tool: [u8; 48],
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
    /// The parameters in force (every one of the law's).
    pub params: ParamSet,
    /// Version of the committed gains.
    pub committed_version: u64,
    /// 1 while the gains in force are on trial.
    pub trial: u32,
    /// History: the number of entries.
    pub entries: u32,
    /// History: the entry asked for.
    pub entry: GainsRecord,
    /// What happened (the reason of a refusal), NUL-padded text.
    pub message: [u8; 120],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_strings_round_trip_and_cut_at_char_boundaries() {
        let mut f = [0u8; 5];
        put_str(&mut f, "abc");
        assert_eq!(get_str(&f), "abc");
        put_str(&mut f, "abcde");
        assert_eq!(get_str(&f), "abcde", "a text that fits is not cut");
        // A cut is marked, at a character boundary.
        put_str(&mut f, "abcdé");
        assert_eq!(get_str(&f), "ab…");
        let mut g = [0u8; 6];
        put_str(&mut g, "aébcdef");
        assert_eq!(get_str(&g), "a\u{e9}…");
    }

    #[test]
    fn axis_names_are_checked() {
        assert!(validate_axis("x-1_a").is_ok());
        assert!(validate_axis("").is_err());
        assert!(validate_axis("a/b").is_err());
    }

    #[test]
    fn wire_enums_round_trip_and_refuse_unknown_numbers() {
        for s in [
            ServoState::Disabled,
            ServoState::Enabled,
            ServoState::Faulted,
        ] {
            assert_eq!(ServoState::try_from(s as u32), Ok(s));
        }
        assert_eq!(
            FaultCause::try_from(42).unwrap_err().to_string(),
            "unknown FaultCause value 42 (is the peer a build of another version?)"
        );
        assert_eq!(LawMode::Smc.to_string(), "smc");
    }

    #[test]
    fn messages_are_fixed_size_and_padding_free() {
        assert_eq!(std::mem::size_of::<EncoderSample>(), 40);
        assert_eq!(std::mem::size_of::<ActuatorCommand>(), 32);
        assert_eq!(std::mem::size_of::<TraceSample>(), 136);
        assert_eq!(std::mem::size_of::<ParamSet>(), 200);
    }

    #[test]
    fn parameter_sets_keep_names_and_values_and_refuse_what_does_not_fit() {
        let set = ParamSet::of(5, [("h1_base", 60.0), ("k1", -0.0)]).unwrap();
        let got: Vec<_> = set.iter().collect();
        assert_eq!(got, [("h1_base", 60.0), ("k1", -0.0)]);
        assert_eq!((set.get("k1"), set.get("k2")), (Some(-0.0), None));
        assert!(ParamSet::of(0, [("a,b", 1.0)]).is_err());
        assert!(ParamSet::of(0, (0..9).map(|_| ("x", 1.0))).is_err());
        assert_eq!(ParamSet::EMPTY.iter().count(), 0);
    }
}
