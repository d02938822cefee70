//! The real-time loop: one code path under both clocks.
//!
//! Per cycle: wait (the absolute-time tick, or the next sample in lockstep), take the newest
//! encoder sample and check it (sequence, age, finite), take a request from the mailbox at
//! this cycle boundary, evaluate the setpoint, step the law, publish the command and the
//! trace sample, update the telemetry.
//!
//! The command goes out on the command blackboard (no loan, no allocation); the trace
//! sample goes into a lock-free queue that the trace thread publishes. Nothing here allocates, locks, logs, or blocks on
//! anything but the tick or the sample.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use control::Law;
use control::any_law::AnyLaw;
use control::guard::{Guard, GuardLimits, GuardTrip};
use control::law::{LawOutput, Setpoint};
use control::law_params::CheckedParams;
use control::profile::{JerkLimitedMove, Profile, Scheduled};
use control::scan::ScanProfile;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use ipc_types::{
    ActuatorCommand, EncoderSample, FaultCause, RevertCause, ServoState, SetpointSample,
    TraceSample, command_flags, encoder_flags, services::newest, trace_flags,
};

use crate::excitation::{ExcitationTable, Playing};
use crate::ports::LoopPorts;
use crate::shared::{Ack, GainsInForce, LoopReply, LoopRequest, Shared, Telemetry, store_f64};

/// What paces the loop.
#[derive(Debug, Clone, Copy)]
pub enum Clock {
    /// The plant's samples: the plant side owns the clock (as a bus cycle or a sync signal
    /// does); the loop wakes on each sample.
    Plant {
        /// Period, ns.
        period_ns: u64,
        /// How the loop waits for a sample.
        wake: PlantWake,
    },
    /// Absolute-time ticks on CLOCK_MONOTONIC (I/O that the loop polls itself).
    Timer {
        /// Period, ns.
        period_ns: u64,
    },
    /// The next encoder sample.
    Lockstep {
        /// Longest wait for a sample before the cycle counts it missing, ns.
        timeout_ns: u64,
        /// Busy-poll this long, ns ...
        spin_ns: u64,
        /// ... then sleep this long between polls, ns.
        sleep_ns: u64,
    },
}

/// How a loop following the plant waits for its sample.
#[derive(Debug, Clone, Copy)]
pub enum PlantWake {
    /// Sleep until just before the sample is due, then poll for it.
    Poll {
        /// Start polling this long before the sample is due, ns (the loop's own wake-up
        /// latency is hidden in it).
        early_ns: u64,
        /// Spin this long, ns, then sleep `sleep_ns` between polls (a plant that has gone
        /// quiet costs no CPU).
        spin_ns: u64,
        /// Sleep between polls after the spin, ns.
        sleep_ns: u64,
    },
    /// Block on the plant's sample event ([`LoopPorts::encoder_ready`]): no spinning, but
    /// the loop is awake only a kernel wake-up after the sample.
    Event,
}

/// What a move or scan request has the loop follow.
#[derive(Debug, Clone, Copy)]
enum Reference {
    /// A point-to-point move.
    Move(JerkLimitedMove),
    /// A scan, forth and back from where it starts.
    Scan(ScanProfile),
}

impl Profile for Reference {
    fn sample(&self, t_s: f64) -> Setpoint {
        match self {
            Reference::Move(m) => m.sample(t_s),
            Reference::Scan(scan) => scan.sample(t_s),
        }
    }

    fn duration_s(&self) -> f64 {
        match self {
            Reference::Move(m) => m.duration_s(),
            Reference::Scan(scan) => scan.duration_s(),
        }
    }
}

/// Fixed parameters of the state machine.
#[derive(Debug, Clone, Copy)]
pub struct ServoParams {
    /// Loop period, s.
    pub period_s: f64,
    /// Safe command, N.
    pub safe_n: f64,
    /// Consecutive bad cycles tolerated.
    pub max_bad_cycles: u32,
    /// Oldest acceptable sample, ns.
    pub max_sample_age_ns: u64,
    /// |y| limit, m.
    pub position_limit_m: f64,
    /// |e| limit, m.
    pub error_limit_m: f64,
    /// |u| limit, N.
    pub command_limit_n: f64,
    /// Setpoint from the stream.
    pub stream: bool,
    /// Oldest acceptable stream setpoint, ns.
    pub stream_max_age_ns: u64,
    /// The guard of trial gains.
    pub guard: GuardLimits,
}

impl ServoParams {
    /// The state machine's parameters of a checked config.
    pub fn from_config(cfg: &crate::config::Config) -> Self {
        let f = &cfg.file;
        Self {
            period_s: cfg.period_s,
            safe_n: f.safe.command_n,
            max_bad_cycles: f.watchdog.max_bad_cycles,
            max_sample_age_ns: f.watchdog.max_sample_age_us * 1000,
            position_limit_m: f.limits.position_m,
            error_limit_m: f.limits.error_m,
            command_limit_n: f.limits.command_n,
            stream: f.setpoint.source == crate::config::SetpointSource::Stream,
            stream_max_age_ns: f.setpoint.stream_max_age_us * 1000,
            guard: cfg.guard,
        }
    }
}

/// The servo state machine and the law: pure apart from its inputs, so tests can drive it.
pub struct Servo {
    p: ServoParams,
    law: AnyLaw,
    state: ServoState,
    expected: Option<u64>,
    bad_run: u32,
    /// The most telling cause seen in the current run of bad cycles.
    bad_cause: FaultCause,
    stale_sp_run: u32,
    last_u: f64,
    /// The position of the last sample the law ran on, m.
    last_y: f64,
    hold: Setpoint,
    profile: Option<Scheduled<Reference>>,
    stream_sp: Option<SetpointSample>,
    fault: FaultCause,
    fault_cycle: u64,
    /// The drive's error code of the last [`FaultCause::DriveFault`].
    fault_code: u16,
    gains_version: u64,
    gains_cycle: u64,
    /// Version of the committed gains.
    committed_version: u64,
    /// The gains in force are on trial.
    trial: Option<Trial>,
    guard: Guard,
    /// The guard tripped on this cycle's output: the trial ends at the next boundary.
    guard_tripped: Option<GuardTrip>,
    /// The last withdrawal of a trial.
    withdrawal: Option<Withdrawal>,
    /// Trials withdrawn.
    withdrawals: u64,
    /// The trace records of the cycles the last catch-up stepped through, oldest first
    /// (sized for the longest gap, so the loop does not allocate).
    missed: Vec<TraceSample>,
    /// The identification excitation's period (written by the control plane).
    excitation_table: std::sync::Arc<ExcitationTable>,
    /// The excitation being played, if any.
    playing: Option<Playing>,
}

/// Trial gains: what they fall back to, and until when they hold.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trial {
    /// The lease's end, CLOCK_MONOTONIC ns.
    until_ns: u64,
    /// The committed gains.
    committed: CheckedParams,
}

/// Why and when a trial was withdrawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Withdrawal {
    /// Why.
    pub cause: RevertCause,
    /// The first cycle back on the committed gains.
    pub cycle: u64,
    /// The guard's measure that tripped it (|e| in m, chatter in N; NaN otherwise).
    pub value: f64,
}

/// One cycle's result.
#[derive(Debug, Clone, Copy)]
pub struct CycleOut {
    /// The command to publish.
    pub command: ActuatorCommand,
    /// The trace sample.
    pub trace: TraceSample,
    /// Whether to send the command (not when Enabled and the sample is missing).
    pub publish_command: bool,
}

/// Counters one cycle adds to.
#[derive(Debug, Clone, Copy, Default)]
pub struct SampleVerdict {
    /// No sample.
    pub missed: bool,
    /// Samples skipped by a short forward gap in the cycle numbers.
    pub missed_count: u64,
    /// Too old.
    pub stale: bool,
    /// Wrong cycle.
    pub out_of_sequence: bool,
    /// NaN or infinite.
    pub non_finite: bool,
    /// Stream setpoint stale.
    pub stale_setpoint: bool,
    /// The plant side's fieldbus did not bring the sample.
    pub bus_fault: bool,
}

impl SampleVerdict {
    /// The fault a run of bad cycles ending with this one means.
    fn cause(&self) -> FaultCause {
        if self.non_finite {
            FaultCause::NonFiniteSample
        } else if self.bus_fault {
            FaultCause::BusFault
        } else if self.out_of_sequence {
            FaultCause::OutOfSequence
        } else if self.stale {
            FaultCause::StaleSamples
        } else {
            FaultCause::MissingSamples
        }
    }
}

/// The sample of this cycle as the loop reads it.
#[derive(Debug, Clone, Copy)]
struct Reading {
    /// The cycle to answer.
    cycle: u64,
    /// The sample can be used by the law.
    good: bool,
    /// The measured position, m (NaN without a sample).
    y: f64,
    /// Whether the command of this cycle goes out.
    publish: bool,
    /// Cycles the plant latched that the loop never saw, just before this one.
    skipped: u64,
    /// The drive's error code, if the sample reports a drive fault.
    drive_fault: Option<u16>,
}

impl Servo {
    /// Disabled, with `law`.
    pub fn new(p: ServoParams, law: AnyLaw) -> Self {
        Self {
            p,
            law,
            state: ServoState::Disabled,
            expected: None,
            bad_run: 0,
            bad_cause: FaultCause::MissingSamples,
            stale_sp_run: 0,
            last_u: p.safe_n,
            last_y: f64::NAN,
            hold: Setpoint::default(),
            profile: None,
            stream_sp: None,
            fault: FaultCause::None,
            fault_cycle: 0,
            fault_code: 0,
            gains_version: 0,
            gains_cycle: 0,
            committed_version: 0,
            trial: None,
            guard: Guard::new(p.guard),
            guard_tripped: None,
            withdrawal: None,
            withdrawals: 0,
            missed: Vec::with_capacity(p.max_bad_cycles as usize + 1),
            excitation_table: std::sync::Arc::new(ExcitationTable::new(0)),
            playing: None,
        }
    }

    /// The servo reading identification excitations from `table` (the one the control plane
    /// writes: [`Shared::excitation`]); without it every excitation is refused.
    pub fn with_excitation_table(mut self, table: std::sync::Arc<ExcitationTable>) -> Self {
        self.excitation_table = table;
        self
    }

    /// The excitation force of `cycle`, if one covers it.
    #[inline]
    fn excitation_at(&self, cycle: u64) -> Option<f64> {
        self.playing
            .and_then(|p| p.index(cycle))
            .map(|i| self.excitation_table.get(i))
    }

    /// Whether an excitation covers `cycle`.
    pub fn exciting(&self, cycle: u64) -> bool {
        self.excitation_at(cycle).is_some()
    }

    fn stop_excitation(&mut self) {
        if self.playing.take().is_some() {
            self.excitation_table.set_busy(false);
        }
    }

    /// Takes the trace records of the cycles stepped through after a gap, oldest first: they
    /// go out before the record of the cycle that ended the gap.
    pub fn take_missed(&mut self) -> std::vec::Drain<'_, TraceSample> {
        self.missed.drain(..)
    }

    /// The state.
    pub fn state(&self) -> ServoState {
        self.state
    }

    /// The last fault and its cycle.
    pub fn fault(&self) -> (FaultCause, u64) {
        (self.fault, self.fault_cycle)
    }

    /// The drive's error code of the last drive fault.
    pub fn fault_code(&self) -> u16 {
        self.fault_code
    }

    /// True while a move is being followed at `cycle`.
    pub fn profile_active(&self, cycle: u64) -> bool {
        self.profile.is_some_and(|p| cycle < p.end_k())
    }

    /// The gains in force: the law owns them, this reports them.
    pub fn gains_in_force(&self) -> GainsInForce {
        GainsInForce {
            params: self.law.params(),
            version: self.gains_version,
            effective_cycle: self.gains_cycle,
            committed_version: self.committed_version,
            trial_until_ns: self.trial.map(|t| t.until_ns),
        }
    }

    /// Starts on committed `gains` of `version` (a restart's, from the state file) before
    /// the first cycle.
    pub fn start_on(&mut self, gains: CheckedParams, version: u64) -> Result<(), &'static str> {
        if !self.law.apply(gains) {
            return Err("the committed gains are another law's");
        }
        self.gains_version = version;
        self.committed_version = version;
        Ok(())
    }

    /// The last withdrawal of trial gains, and how many there were.
    pub fn withdrawals(&self) -> (Option<Withdrawal>, u64) {
        (self.withdrawal, self.withdrawals)
    }

    fn apply_gains(
        &mut self,
        gains: CheckedParams,
        version: u64,
        until: Option<u64>,
        cycle: u64,
    ) -> Ack {
        let before = self.law.params_in_force();
        if !self.law.apply(gains) {
            return Ack::NoGains;
        }
        match until {
            Some(until_ns) => {
                // A trial after a trial falls back to the same committed gains.
                let committed = self.trial.map_or(before, |t| t.committed);
                self.trial = Some(Trial {
                    until_ns,
                    committed,
                });
                self.guard.reset();
            }
            _ => {
                self.trial = None;
                self.committed_version = version;
            }
        }
        self.guard_tripped = None;
        self.gains_version = version;
        self.gains_cycle = cycle;
        Ack::Done
    }

    /// Ends the trial at this cycle boundary: the committed gains from `cycle` on.
    fn withdraw(&mut self, cause: RevertCause, value: f64, cycle: u64) {
        if let Some(t) = self.trial.take() {
            // The law took the trial's gains, so it takes the committed ones.
            self.law.apply(t.committed);
            self.gains_version = self.committed_version;
            self.gains_cycle = cycle;
        }
        self.guard_tripped = None;
        self.withdrawal = Some(Withdrawal {
            cause,
            cycle,
            value,
        });
        self.withdrawals += 1;
    }

    /// At the cycle boundary: a guard trip of the last cycle, or a lease that has run out,
    /// ends the trial.
    fn end_trial_if_due(&mut self, now_ns: u64, cycle: u64) {
        // The guard ends an identification's excitation as it ends a trial.
        let tripped = match self.guard_tripped {
            Some(GuardTrip::Error(e)) => Some((RevertCause::GuardError, e)),
            Some(GuardTrip::Chatter(c)) => Some((RevertCause::GuardChatter, c)),
            None => None,
        };
        if let Some((cause, value)) = tripped {
            self.stop_excitation();
            self.withdraw(cause, value, cycle);
        } else if self.trial.is_some_and(|t| now_ns >= t.until_ns) {
            self.withdraw(RevertCause::LeaseLapsed, f64::NAN, cycle);
        }
    }

    fn trip(&mut self, cause: FaultCause, cycle: u64) {
        self.state = ServoState::Faulted;
        self.fault = cause;
        self.fault_cycle = cycle;
        self.profile = None;
        self.stop_excitation();
    }

    fn setpoint(&self, cycle: u64) -> Setpoint {
        if let Some(p) = &self.profile {
            if cycle >= p.start_k {
                return p.at(cycle);
            }
        }
        self.hold
    }

    /// Starts following `reference` at `cycle`, to hold `end_m` after it.
    fn follow(&mut self, reference: Reference, end_m: f64, cycle: u64) -> Ack {
        self.hold = Setpoint::hold(end_m);
        self.profile = Some(Scheduled {
            profile: reference,
            start_k: cycle,
            period_s: self.p.period_s,
        });
        Ack::Done
    }

    fn handle(&mut self, req: LoopRequest, cycle: u64, good: bool, y: f64) -> Ack {
        match req {
            LoopRequest::Enable => match self.state {
                ServoState::Faulted => Ack::Faulted,
                ServoState::Enabled => Ack::Done,
                ServoState::Disabled if !good => Ack::NoSample,
                ServoState::Disabled => {
                    self.state = ServoState::Enabled;
                    self.law.reset();
                    self.last_y = f64::NAN;
                    self.hold = Setpoint::hold(y);
                    self.profile = None;
                    self.bad_run = 0;
                    self.stale_sp_run = 0;
                    Ack::Done
                }
            },
            LoopRequest::Disable => match self.state {
                ServoState::Faulted => Ack::Faulted,
                _ => {
                    self.state = ServoState::Disabled;
                    self.profile = None;
                    self.stop_excitation();
                    Ack::Done
                }
            },
            LoopRequest::Excite { .. } if self.state != ServoState::Enabled => Ack::NotEnabled,
            LoopRequest::Excite { .. } if self.profile_active(cycle) || self.exciting(cycle) => {
                Ack::Busy
            }
            LoopRequest::Excite {
                period_samples,
                periods,
            } => {
                if period_samples == 0 || period_samples as usize > self.excitation_table.capacity()
                {
                    return Ack::MoveRefused;
                }
                self.playing = Some(Playing {
                    start_cycle: cycle,
                    period: period_samples,
                    end_cycle: cycle + period_samples * periods,
                });
                self.excitation_table.set_busy(true);
                self.guard.reset();
                Ack::Done
            }
            LoopRequest::Move { .. } | LoopRequest::Scan(_)
                if self.state != ServoState::Enabled =>
            {
                Ack::NotEnabled
            }
            LoopRequest::Move { .. } | LoopRequest::Scan(_)
                if self.profile_active(cycle) || self.exciting(cycle) =>
            {
                Ack::Busy
            }
            LoopRequest::Move { target_m, limits } => {
                let from = self.setpoint(cycle).position_m;
                match JerkLimitedMove::new(from, target_m, limits) {
                    Ok(m) => self.follow(Reference::Move(m), target_m, cycle),
                    Err(_) => Ack::MoveRefused,
                }
            }
            LoopRequest::Scan(scan) => {
                let from = self.setpoint(cycle).position_m;
                if (from + scan.stroke_m()).abs() > self.p.position_limit_m {
                    return Ack::MoveRefused;
                }
                self.follow(Reference::Scan(scan.starting_at(from)), from, cycle)
            }
            LoopRequest::ResetFault => {
                if self.state != ServoState::Faulted {
                    return Ack::NotFaulted;
                }
                self.state = ServoState::Disabled;
                self.bad_run = 0;
                self.expected = None;
                Ack::Done
            }
            // At this cycle boundary: this cycle's step already uses them.
            LoopRequest::Gains {
                gains,
                version,
                trial_until_ns,
            } => self.apply_gains(gains, version, trial_until_ns, cycle),
            LoopRequest::Renew(until_ns) => match self.trial.as_mut() {
                Some(t) => {
                    t.until_ns = until_ns;
                    Ack::Done
                }
                None => Ack::NoTrial,
            },
            LoopRequest::Release => match self.trial {
                Some(_) => {
                    self.withdraw(RevertCause::Released, f64::NAN, cycle);
                    Ack::Done
                }
                None => Ack::NoTrial,
            },
            LoopRequest::GetGains => Ack::Done,
        }
    }

    /// Runs one cycle on the newest sample (if any) and a request (if any): read the sample,
    /// take the request at the cycle boundary, update the law, write command and trace.
    /// Returns `None` while no plant has been seen (nothing to answer).
    pub fn cycle(
        &mut self,
        sample: Option<EncoderSample>,
        now_ns: u64,
        request: Option<LoopRequest>,
        stream: Option<SetpointSample>,
        verdict: &mut SampleVerdict,
    ) -> (Option<CycleOut>, Option<(Ack, u64)>) {
        let Some(r) = self.read(sample, now_ns, verdict) else {
            let ack = request.map(|r| (self.handle(r, 0, false, f64::NAN), 0));
            return (None, ack);
        };
        // The cycles the loop never saw came before this boundary: they ran (and are traced)
        // with the state and gains in force then, not with what this cycle's request brings.
        self.catch_up(&r);
        let ack = request.map(|req| (self.handle(req, r.cycle, r.good, r.y), r.cycle));
        self.end_trial_if_due(now_ns, r.cycle);
        let (sp, mut flags) = self.reference(r.cycle, now_ns, stream, verdict);
        let (out, u, cmd_flags, law_flags) = self.update(&r, &sp, verdict);
        flags |= law_flags;
        let out = Some(self.write(&r, &sp, &out, u, cmd_flags, flags));
        if self.playing.is_some_and(|p| r.cycle + 1 >= p.end_cycle) {
            self.stop_excitation();
        }
        (out, ack)
    }

    /// Read: checks the sample against the expected cycle, its age and its value.
    fn read(
        &mut self,
        sample: Option<EncoderSample>,
        now_ns: u64,
        verdict: &mut SampleVerdict,
    ) -> Option<Reading> {
        let enabled = self.state == ServoState::Enabled;
        let Some(s) = sample else {
            // Nothing to answer but the cycle the plant should be at; Faulted, the safe
            // command is asserted anyway.
            let e = self.expected?;
            verdict.missed = enabled;
            return Some(Reading {
                cycle: e,
                good: false,
                y: f64::NAN,
                publish: self.state == ServoState::Faulted,
                skipped: 0,
                drive_fault: None,
            });
        };
        let non_finite = !s.position_m.is_finite();
        let bus_fault = s.flags & encoder_flags::BUS_FAULT != 0;
        let stale = now_ns.saturating_sub(s.timestamp_ns) > self.p.max_sample_age_ns;
        let (oos, gap) = match self.expected {
            None => (false, 0),
            Some(e) if s.cycle == e => (false, 0),
            // A short forward gap: samples were lost, this one is good.
            Some(e) if s.cycle > e && s.cycle - e <= u64::from(self.p.max_bad_cycles) + 1 => {
                (false, s.cycle - e)
            }
            Some(_) => (true, 0),
        };
        if enabled {
            verdict.non_finite = non_finite;
            verdict.out_of_sequence = oos;
            verdict.stale = stale;
            verdict.bus_fault = bus_fault;
            verdict.missed_count = gap;
        }
        // An out-of-sequence sample is answered (with the held command) for the cycle the
        // plant should be at.
        let cycle = match (enabled && oos, self.expected) {
            (true, Some(e)) => e,
            _ => s.cycle,
        };
        self.expected = Some(cycle.wrapping_add(1));
        Some(Reading {
            cycle,
            good: !(non_finite || oos || stale || bus_fault),
            y: s.position_m,
            publish: true,
            skipped: gap,
            drive_fault: s.drive_fault(),
        })
    }

    /// The setpoint of this cycle: the profile's, or the external stream's while it is fresh.
    fn reference(
        &mut self,
        cycle: u64,
        now_ns: u64,
        stream: Option<SetpointSample>,
        verdict: &mut SampleVerdict,
    ) -> (Setpoint, u32) {
        let mut flags = 0;
        let mut sp = self.setpoint(cycle);
        if self.p.stream {
            if let Some(s) = stream {
                self.stream_sp = Some(s);
            }
        }
        if self.p.stream && self.state == ServoState::Enabled {
            flags |= trace_flags::EXTERNAL_SETPOINT;
            match self.stream_sp {
                Some(s) if now_ns.saturating_sub(s.timestamp_ns) <= self.p.stream_max_age_ns => {
                    self.stale_sp_run = 0;
                    sp = Setpoint {
                        position_m: s.position_m,
                        velocity_mps: s.velocity_mps,
                        accel_mps2: s.accel_mps2,
                    };
                    self.hold = Setpoint::hold(s.position_m);
                }
                _ => {
                    verdict.stale_setpoint = true;
                    self.stale_sp_run += 1;
                    if self.stale_sp_run > self.p.max_bad_cycles {
                        self.trip(FaultCause::StaleSetpoint, cycle);
                    }
                }
            }
        }
        if self.profile_active(cycle) {
            flags |= trace_flags::PROFILE_ACTIVE;
        }
        (sp, flags)
    }

    /// The limit a law output passes, if any.
    fn limit_passed(&self, out: &LawOutput, y: f64) -> Option<FaultCause> {
        let p = &self.p;
        if !out.u_n.is_finite() {
            Some(FaultCause::NonFiniteCommand)
        } else if y.abs() > p.position_limit_m {
            Some(FaultCause::PositionLimit)
        } else if out.error_m.abs() > p.error_limit_m {
            Some(FaultCause::ErrorLimit)
        } else if out.u_n.abs() > p.command_limit_n {
            Some(FaultCause::CommandLimit)
        } else {
            None
        }
    }

    /// Update: steps the law on a good sample, holds the last command on a bad one, trips
    /// on a limit or a run of bad samples. Returns the law's output, the command, its flags
    /// and the trace flags it adds.
    fn update(
        &mut self,
        r: &Reading,
        sp: &Setpoint,
        verdict: &SampleVerdict,
    ) -> (LawOutput, f64, u32, u32) {
        let mut out = LawOutput::default();
        if let (ServoState::Enabled, Some(code)) = (self.state, r.drive_fault) {
            // The drive has stopped driving: no bad-cycle budget, the loop faults at once.
            self.fault_code = code;
            self.trip(FaultCause::DriveFault, r.cycle);
        }
        if self.state == ServoState::Enabled {
            if r.good {
                self.bad_run = 0;
                out = self.law.step(sp, r.y);
                self.last_y = r.y;
                // The excitation is added at the plant input, outside the law: the command
                // (and its limit) is the sum.
                let command = LawOutput {
                    u_n: out.u_n + self.excitation_at(r.cycle).unwrap_or(0.0),
                    ..out
                };
                match self.limit_passed(&command, r.y) {
                    Some(c) => self.trip(c, r.cycle),
                    None => {
                        if self.trial.is_some() || self.exciting(r.cycle) {
                            self.guard_tripped = self.guard.observe(out.error_m, out.u_sw_n);
                        }
                        self.last_u = command.u_n;
                        return (out, command.u_n, command_flags::ENABLED, 0);
                    }
                }
            } else {
                if self.bad_run == 0 {
                    self.bad_cause = FaultCause::MissingSamples;
                }
                self.bad_run += 1;
                // Following the plant, cycles with no sample interleave with the bad samples
                // themselves: the run is named for the worst kind in it, not its last cycle.
                let cause = verdict.cause();
                if cause != FaultCause::MissingSamples {
                    self.bad_cause = cause;
                }
                if self.bad_run > self.p.max_bad_cycles {
                    self.trip(self.bad_cause, r.cycle);
                } else {
                    out.u_n = self.last_u;
                    let flags = command_flags::ENABLED | command_flags::HOLD;
                    return (out, self.last_u, flags, trace_flags::BAD_SAMPLE);
                }
                return (
                    self.safe_output(sp, r.y),
                    self.p.safe_n,
                    command_flags::SAFE,
                    trace_flags::BAD_SAMPLE,
                );
            }
        }
        (
            self.safe_output(sp, r.y),
            self.p.safe_n,
            command_flags::SAFE,
            0,
        )
    }

    /// Steps the law through the cycles the loop never saw (a gap of missed samples), on the
    /// straight line from the last sample to this one, so that its derivative, integrator
    /// and fractional memory see every period pass rather than one step spanning many (at
    /// 10 kHz a 3 ms host stall otherwise reads as a 30× derivative spike). Their commands
    /// were never sent: each is traced (flagged `MISSED`) with the command the plant held.
    fn catch_up(&mut self, r: &Reading) {
        self.missed.clear();
        let running = self.state == ServoState::Enabled && r.good && r.drive_fault.is_none();
        if !running || r.skipped == 0 || !self.last_y.is_finite() {
            return;
        }
        let first = r.cycle - r.skipped;
        let n = (r.skipped + 1) as f64;
        for j in 0..r.skipped {
            let y = self.last_y + (r.y - self.last_y) * (j + 1) as f64 / n;
            let k = first + j;
            let sp = self.setpoint(k);
            let out = self.law.step(&sp, y);
            // Flagged as the cycle would have been: a missed cycle mid-move is still in it.
            let active = match self.profile_active(k) {
                true => trace_flags::PROFILE_ACTIVE,
                false => 0,
            };
            let flags = trace_flags::MISSED | active;
            let record = self.trace(k, &sp, y, &out, self.last_u, flags);
            self.missed.push(record);
        }
    }

    fn safe_output(&self, sp: &Setpoint, y: f64) -> LawOutput {
        LawOutput {
            error_m: sp.position_m - y,
            u_n: self.p.safe_n,
            ..LawOutput::default()
        }
    }

    /// Write: the command and the trace sample of this cycle.
    fn write(
        &self,
        r: &Reading,
        sp: &Setpoint,
        out: &LawOutput,
        u: f64,
        cmd_flags: u32,
        flags: u32,
    ) -> CycleOut {
        let command = ActuatorCommand {
            cycle: r.cycle,
            timestamp_ns: 0,
            force_n: u,
            flags: cmd_flags,
            reserved: 0,
        };
        CycleOut {
            command,
            trace: self.trace(r.cycle, sp, r.y, out, u, flags),
            publish_command: r.publish || self.state == ServoState::Faulted,
        }
    }

    /// The trace record of `cycle` (its times are stamped when it is published).
    fn trace(
        &self,
        cycle: u64,
        sp: &Setpoint,
        y: f64,
        out: &LawOutput,
        u: f64,
        flags: u32,
    ) -> TraceSample {
        let exc = self.excitation_at(cycle);
        let flags = flags | exc.map_or(0, |_| trace_flags::EXCITING);
        TraceSample {
            cycle,
            timestamp_ns: 0,
            r_m: sp.position_m,
            v_mps: sp.velocity_mps,
            a_mps2: sp.accel_mps2,
            y_m: y,
            e_m: out.error_m,
            sliding: out.sliding,
            u_ff_n: out.u_ff_n,
            u_fb_n: out.u_fb_n,
            u_sw_n: out.u_sw_n,
            u_n: u,
            gains_version: self.gains_version,
            profile_start_cycle: self.profile.map_or(u64::MAX, |p| p.start_k),
            state: self.state as u32,
            flags: flags | self.gains_flags(cycle),
            wake_ns: 0,
            command_delay_ns: 0,
            u_exc_n: exc.unwrap_or(0.0),
        }
    }

    /// The trace flags of the gains a record of `cycle` was computed with.
    fn gains_flags(&self, cycle: u64) -> u32 {
        let trial = match self.trial {
            Some(_) => trace_flags::TRIAL,
            None => 0,
        };
        match self.withdrawal {
            Some(w) if w.cycle == cycle && self.gains_cycle == cycle => {
                trial | trace_flags::REVERTED
            }
            _ => trial,
        }
    }

    /// The command to send on the way out: the safe command for the next cycle.
    pub fn safe_command(&self) -> ActuatorCommand {
        ActuatorCommand {
            cycle: self.expected.unwrap_or(0),
            timestamp_ns: servo_rt::now_ns(),
            force_n: self.p.safe_n,
            flags: command_flags::SAFE,
            reserved: 0,
        }
    }
}

/// Cycles of start-up, counted from the first encoder sample, before the allocation counter
/// is armed. From the first sample on, not from the start: iceoryx2 sets up a port's
/// connection to a new publisher (allocating) on the receiving thread, so a plant that starts
/// after the daemon is connected by the loop itself. The same holds for a plant that comes
/// back (a restarted emulator or adapter: about 35 allocations): a plant silent for this
/// many periods is gone, the counter is disarmed, and armed again as at start-up. The axis
/// faulted on the silence long before (the watchdog), so nothing is driven meanwhile.
pub const WARM_UP_CYCLES: u64 = 1000;

/// What the wait of one cycle brought.
struct Wake {
    /// When the loop woke, ns.
    woke_ns: u64,
    /// The newest sample, if one came.
    sample: Option<EncoderSample>,
    /// Wake-up latency: behind the tick (own timer) or behind the sample's stamp, ns.
    latency_ns: Option<u64>,
    /// The tick was missed by more than a period.
    overrun: bool,
}

/// The loop's clock and what it remembers between cycles.
struct Pacer {
    clock: Clock,
    /// Own timer: the next tick; following the plant: when its next sample is due.
    next_deadline_ns: u64,
    /// The loop's period, ns: a command written later than this after its sample's latch
    /// is late.
    period_ns: u64,
    /// Lockstep: (cycle, wake-up time, write time) of the last command an Enabled cycle wrote.
    sent: Option<(u64, u64, u64)>,
}

impl Pacer {
    fn new(clock: Clock, period_ns: u64) -> Self {
        let period = match clock {
            Clock::Timer { period_ns } => period_ns,
            Clock::Plant { .. } | Clock::Lockstep { .. } => 0,
        };
        Self {
            clock,
            next_deadline_ns: servo_rt::now_ns() + period,
            period_ns,
            sent: None,
        }
    }

    /// Waits for this cycle: the next sample of the plant, the absolute-time tick, or the
    /// next sample in lockstep.
    fn wait(&mut self, ports: &LoopPorts, shared: &Shared) -> Wake {
        match self.clock {
            Clock::Plant { period_ns, wake } => {
                let now = servo_rt::now_ns();
                // Before the first sample (or after the plant went quiet for a period) the
                // sample is due now.
                let due = self.next_deadline_ns.max(now);
                let give_up = due + period_ns;
                let sample = match (wake, ports.encoder_ready.as_ref()) {
                    (PlantWake::Event, Some(ready)) => {
                        wait_for_event(ready, give_up, shared.stop, || newest(&ports.encoder))
                    }
                    // `loop_ports` opens the event for this wake: never without it (and if
                    // it were, the watchdog would fault the axis on the missed samples).
                    (PlantWake::Event, None) => None,
                    (
                        PlantWake::Poll {
                            early_ns,
                            spin_ns,
                            sleep_ns,
                        },
                        _,
                    ) => {
                        let from = due.saturating_sub(early_ns);
                        servo_rt::sleep_until(from);
                        servo_rt::clock::poll_until(
                            from,
                            give_up,
                            early_ns + spin_ns,
                            sleep_ns,
                            shared.stop,
                            || newest(&ports.encoder),
                        )
                    }
                };
                let woke_ns = servo_rt::now_ns();
                self.next_deadline_ns = match sample {
                    Some(s) => s.timestamp_ns + period_ns,
                    // Missed: the next one is due a period on.
                    None => give_up,
                };
                Wake {
                    woke_ns,
                    sample,
                    latency_ns: sample.map(|s| woke_ns.saturating_sub(s.timestamp_ns)),
                    overrun: false,
                }
            }
            Clock::Timer { period_ns } => {
                servo_rt::sleep_until(self.next_deadline_ns);
                let woke_ns = servo_rt::now_ns();
                let latency = woke_ns.saturating_sub(self.next_deadline_ns);
                self.next_deadline_ns += period_ns;
                let overrun = woke_ns >= self.next_deadline_ns;
                if overrun {
                    // Resynchronise on the grid; never try to catch up.
                    let behind = (woke_ns - self.next_deadline_ns) / period_ns + 1;
                    self.next_deadline_ns += behind * period_ns;
                }
                Wake {
                    woke_ns,
                    sample: newest(&ports.encoder),
                    latency_ns: Some(latency),
                    overrun,
                }
            }
            Clock::Lockstep {
                timeout_ns,
                spin_ns,
                sleep_ns,
            } => {
                let start = servo_rt::now_ns();
                let sample = servo_rt::clock::poll_until(
                    start,
                    start + timeout_ns,
                    spin_ns,
                    sleep_ns,
                    shared.stop,
                    || newest(&ports.encoder),
                );
                let woke_ns = servo_rt::now_ns();
                // The plant answers command k with sample k + 1.
                if let (Some(s), Some((k, woke_k, written))) = (sample, self.sent.take()) {
                    if s.cycle == k.wrapping_add(1) {
                        shared
                            .tele
                            .round_trip
                            .record(woke_ns.saturating_sub(written));
                        shared
                            .tele
                            .lockstep_cycle
                            .record(woke_ns.saturating_sub(woke_k));
                    }
                }
                Wake {
                    woke_ns,
                    sample,
                    latency_ns: sample.map(|s| woke_ns.saturating_sub(s.timestamp_ns)),
                    overrun: false,
                }
            }
        }
    }
}

/// Blocks on the plant's sample event until a sample comes (`take`), `give_up` or `stop`.
fn wait_for_event(
    ready: &Listener<ipc::Service>,
    give_up: u64,
    stop: &AtomicBool,
    mut take: impl FnMut() -> Option<EncoderSample>,
) -> Option<EncoderSample> {
    loop {
        if let Some(s) = take() {
            return Some(s);
        }
        let now = servo_rt::now_ns();
        if now >= give_up || stop.load(Ordering::Relaxed) {
            return None;
        }
        // The plant notifies after it publishes: a notice of a sample already taken wakes
        // this once for nothing.
        let _ = ready.timed_wait(|_| {}, Duration::from_nanos(give_up - now));
    }
}

/// Runs the loop until `shared.stop` is set, then outputs the safe command.
pub fn run(ports: &LoopPorts, clock: Clock, servo: &mut Servo, shared: &Shared) {
    let mut pacer = Pacer::new(clock, (servo.p.period_s * 1e9).round() as u64);
    let mut cycles: u64 = 0;
    // The cycle count at which the allocation counter is armed, once a sample has come.
    let mut arm_at: Option<u64> = None;
    let period_ns = (servo.p.period_s * 1e9).round() as u64;
    let mut last_sample_ns = servo_rt::now_ns();
    while !shared.stop.load(Ordering::Relaxed) {
        let wake = pacer.wait(ports, shared);
        match wake.sample {
            Some(_) => last_sample_ns = wake.woke_ns,
            None if arm_at.is_some()
                && wake.woke_ns.saturating_sub(last_sample_ns) > WARM_UP_CYCLES * period_ns =>
            {
                // The plant is gone: the next one's connection is a start-up again.
                servo_rt::alloc::count_this_thread(false);
                arm_at = None;
            }
            None => {}
        }
        // The request of this cycle boundary, the stream setpoint.
        let request = shared.mailbox.pop();
        let stream = ports.setpoint.as_ref().and_then(newest);
        let mut v = SampleVerdict::default();
        let (out, ack) = servo.cycle(
            wake.sample,
            wake.woke_ns,
            request.map(|(_, r)| r),
            stream,
            &mut v,
        );
        if let Some(out) = out {
            publish(ports, shared, servo, out, &wake, &mut pacer);
        }
        if let (Some((seq, _)), Some((ack, cycle))) = (request, ack) {
            // The queue is sized for the mailbox: a full one means nobody is waiting.
            let _ = shared.replies.push(LoopReply {
                seq,
                ack,
                cycle,
                gains: servo.gains_in_force(),
            });
        }
        cycles += 1;
        if wake.sample.is_some() && arm_at.is_none() {
            arm_at = Some(cycles + WARM_UP_CYCLES);
        }
        if arm_at == Some(cycles) {
            // Start-up is over (ports connected to the plant, caches warm): from here on
            // every allocation of this thread is counted and reported.
            servo_rt::alloc::count_this_thread(true);
        }
        record(&shared.tele, servo, &wake, &v, cycles);
    }
    ports.command.write(servo.safe_command());
    shared
        .tele
        .state
        .store(ServoState::Disabled as u32, Ordering::Relaxed);
}

/// Write: the command to the plant, the trace sample to the trace thread's queue.
fn publish(
    ports: &LoopPorts,
    shared: &Shared,
    servo: &mut Servo,
    mut out: CycleOut,
    wake: &Wake,
    pacer: &mut Pacer,
) {
    let tele = &shared.tele;
    let t = servo_rt::now_ns();
    for mut missed in servo.take_missed() {
        missed.timestamp_ns = t;
        if shared.trace.push(missed).is_err() {
            tele.trace_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
    out.command.timestamp_ns = t;
    out.trace.timestamp_ns = t;
    if wake.overrun {
        out.trace.flags |= trace_flags::OVERRUN;
    }
    if let Some(s) = wake.sample {
        out.trace.wake_ns = saturating_u32(wake.woke_ns.saturating_sub(s.timestamp_ns));
    }
    if out.publish_command {
        ports.command.write(out.command);
        if out.command.flags & command_flags::ENABLED != 0 {
            pacer.sent = Some((out.command.cycle, wake.woke_ns, t));
        }
        if let Some(s) = wake.sample.filter(|s| s.cycle == out.command.cycle) {
            let delay = t.saturating_sub(s.timestamp_ns);
            out.trace.command_delay_ns = saturating_u32(delay);
            tele.command_delay.record(delay);
            if delay > pacer.period_ns {
                tele.late_commands.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    if shared.trace.push(out.trace).is_err() {
        tele.trace_dropped.fetch_add(1, Ordering::Relaxed);
    }
    tele.cycle.store(out.command.cycle, Ordering::Relaxed);
    store_f64(&tele.position_m, out.trace.y_m);
    store_f64(&tele.error_m, out.trace.e_m);
    store_f64(&tele.command_n, out.command.force_n);
    tele.profile_active
        .store(servo.profile_active(out.command.cycle), Ordering::Relaxed);
}

fn saturating_u32(ns: u64) -> u32 {
    ns.min(u64::from(u32::MAX)) as u32
}

/// Statistics of the cycle, for the status.
fn record(tele: &Telemetry, servo: &Servo, wake: &Wake, v: &SampleVerdict, cycles: u64) {
    let done = servo_rt::now_ns();
    if let Some(l) = wake.latency_ns {
        tele.latency.record(l);
    }
    tele.compute.record(done.saturating_sub(wake.woke_ns));
    tele.cycles.store(cycles, Ordering::Relaxed);
    tele.state.store(servo.state() as u32, Ordering::Relaxed);
    let g = servo.gains_in_force();
    tele.gains_version.store(g.version, Ordering::Relaxed);
    tele.committed_version
        .store(g.committed_version, Ordering::Relaxed);
    tele.gains_trial
        .store(g.trial_until_ns.is_some(), Ordering::Relaxed);
    if let Some(k) = g.params.ismc() {
        store_f64(&tele.kappa, k.kappa());
        store_f64(&tele.eps, k.eps());
    }
    if let (Some(w), n) = servo.withdrawals() {
        tele.last_revert.store(w.cause as u32, Ordering::Relaxed);
        tele.revert_cycle.store(w.cycle, Ordering::Relaxed);
        store_f64(&tele.revert_value, w.value);
        tele.reverts.store(n, Ordering::Relaxed);
    }
    let (cause, at) = servo.fault();
    tele.last_fault.store(cause as u32, Ordering::Relaxed);
    tele.fault_cycle.store(at, Ordering::Relaxed);
    tele.fault_code
        .store(u32::from(servo.fault_code()), Ordering::Relaxed);
    let add = |a: &std::sync::atomic::AtomicU64, n: u64| {
        if n > 0 {
            a.fetch_add(n, Ordering::Relaxed);
        }
    };
    add(&tele.overruns, wake.overrun as u64);
    add(&tele.missed, v.missed as u64 + v.missed_count);
    add(&tele.late, v.stale as u64);
    add(&tele.out_of_sequence, v.out_of_sequence as u64);
    add(&tele.non_finite, v.non_finite as u64);
    add(&tele.stale_setpoints, v.stale_setpoint as u64);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config;
    use control::profile::MoveLimits;

    fn servo() -> Servo {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/config/wafer-ismc.servo.toml"
        ))
        .unwrap();
        let cfg = config::parse(&text, "t", std::path::Path::new(".")).unwrap();
        Servo::new(ServoParams::from_config(&cfg), cfg.law)
    }

    fn sample(cycle: u64, now: u64) -> Option<EncoderSample> {
        Some(EncoderSample {
            cycle,
            timestamp_ns: now,
            position_m: 0.0,
            applied_force_n: 0.0,
            flags: 0,
            reserved: 0,
        })
    }

    fn step(
        s: &mut Servo,
        smp: Option<EncoderSample>,
        req: Option<LoopRequest>,
    ) -> (Option<CycleOut>, Option<Ack>) {
        let mut v = SampleVerdict::default();
        let (out, ack) = s.cycle(smp, smp.map_or(0, |x| x.timestamp_ns), req, None, &mut v);
        (out, ack.map(|a| a.0))
    }

    #[test]
    fn enable_needs_a_good_sample_and_a_move_needs_enabled() {
        let mut s = servo();
        assert_eq!(
            step(&mut s, None, Some(LoopRequest::Enable)).1,
            Some(Ack::NoSample)
        );
        let limits = MoveLimits {
            velocity_mps: 1.0,
            accel_mps2: 10.0,
            jerk_mps3: 1000.0,
        };
        let mv = LoopRequest::Move {
            target_m: 0.1,
            limits,
        };
        assert_eq!(
            step(&mut s, sample(0, 1), Some(mv)).1,
            Some(Ack::NotEnabled)
        );
        assert_eq!(
            step(&mut s, sample(1, 2), Some(LoopRequest::Enable)).1,
            Some(Ack::Done)
        );
        assert_eq!(s.state(), ServoState::Enabled);
        assert_eq!(step(&mut s, sample(2, 3), Some(mv)).1, Some(Ack::Done));
        assert_eq!(step(&mut s, sample(3, 4), Some(mv)).1, Some(Ack::Busy));
    }

    #[test]
    fn excitation_is_added_to_the_command_traced_apart_and_only_enabled_at_rest() {
        let table = std::sync::Arc::new(ExcitationTable::new(8));
        let mut s = servo().with_excitation_table(std::sync::Arc::clone(&table));
        table.write(&[1.0, -2.0, 3.0]).expect("free");
        let excite = LoopRequest::Excite {
            period_samples: 3,
            periods: 2,
        };
        assert_eq!(
            step(&mut s, sample(0, 1), Some(excite)).1,
            Some(Ack::NotEnabled)
        );
        assert!(!table.busy());
        step(&mut s, sample(1, 2), Some(LoopRequest::Enable));
        let (out, ack) = step(&mut s, sample(2, 3), Some(excite));
        assert_eq!(ack, Some(Ack::Done));
        assert!(table.busy(), "the control plane may not rewrite it now");
        let mut seen = vec![out.expect("out").trace];
        let mv = LoopRequest::Move {
            target_m: 0.1,
            limits: MoveLimits {
                velocity_mps: 1.0,
                accel_mps2: 10.0,
                jerk_mps3: 1000.0,
            },
        };
        let (out, ack) = step(&mut s, sample(3, 4), Some(mv));
        assert_eq!(ack, Some(Ack::Busy), "no move while exciting");
        seen.push(out.expect("out").trace);
        for k in 4..9 {
            seen.push(step(&mut s, sample(k, k + 1), None).0.expect("out").trace);
        }
        let exc: Vec<f64> = seen.iter().map(|t| t.u_exc_n).collect();
        assert_eq!(exc, [1.0, -2.0, 3.0, 1.0, -2.0, 3.0, 0.0]);
        for t in &seen {
            let law = t.u_ff_n + t.u_fb_n + t.u_sw_n;
            assert_eq!(t.u_n, law + t.u_exc_n, "cycle {}", t.cycle);
            let flagged = t.flags & trace_flags::EXCITING != 0;
            assert_eq!(flagged, t.cycle < 8, "cycle {}", t.cycle);
        }
        assert!(!table.busy(), "played out: free again");
        // A disable ends an excitation at once.
        table.write(&[5.0]).expect("free");
        step(
            &mut s,
            sample(9, 10),
            Some(LoopRequest::Excite {
                period_samples: 1,
                periods: 100,
            }),
        );
        step(&mut s, sample(10, 11), Some(LoopRequest::Disable));
        assert!(!table.busy());
        let t = step(&mut s, sample(11, 12), None).0.expect("out").trace;
        assert_eq!(t.u_exc_n, 0.0);
        // A fault (here: the samples stop past the watchdog) ends it too.
        step(&mut s, sample(12, 13), Some(LoopRequest::Enable));
        step(
            &mut s,
            sample(13, 14),
            Some(LoopRequest::Excite {
                period_samples: 1,
                periods: 1000,
            }),
        );
        assert!(table.busy());
        for _ in 0..200 {
            step(&mut s, None, None);
        }
        assert_eq!(s.state(), ServoState::Faulted);
        assert!(!table.busy(), "a fault ends the excitation");
        assert!(!s.exciting(20));
    }

    #[test]
    fn the_guard_ends_an_excitation_and_the_axis_stays_enabled() {
        let table = std::sync::Arc::new(ExcitationTable::new(8));
        let mut s = servo().with_excitation_table(std::sync::Arc::clone(&table));
        table.write(&[1.0]).expect("free");
        step(&mut s, sample_at(0, 0.0), Some(LoopRequest::Enable));
        let excite = LoopRequest::Excite {
            period_samples: 1,
            periods: 1000,
        };
        step(&mut s, sample_at(1, 0.0), Some(excite));
        // The stage 5 mm off: past the guard band (1 mm), inside the error limit (50 mm).
        step(&mut s, sample_at(2, 5e-3), None);
        assert!(s.exciting(3));
        let t = step(&mut s, sample_at(3, 5e-3), None).0.unwrap().trace;
        assert_eq!(
            (t.u_exc_n, t.flags & trace_flags::EXCITING),
            (0.0, 0),
            "ended at the boundary"
        );
        assert!(!table.busy());
        assert_eq!(s.state(), ServoState::Enabled);
        let w = s.withdrawals().0.unwrap();
        assert_eq!(
            (w.cause, w.cycle, w.value),
            (RevertCause::GuardError, 3, -5e-3)
        );
        assert_eq!(
            s.gains_in_force().version,
            0,
            "no trial: the gains are as they were"
        );
    }

    #[test]
    fn missing_samples_past_the_watchdog_fault_and_reset_disables() {
        let mut s = servo();
        step(&mut s, sample(0, 1), Some(LoopRequest::Enable));
        let max = ServoParams::from_config(&{
            let text = std::fs::read_to_string(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../deploy/config/wafer-ismc.servo.toml"
            ))
            .unwrap();
            config::parse(&text, "t", std::path::Path::new(".")).unwrap()
        })
        .max_bad_cycles;
        for i in 0..max {
            let (out, _) = step(&mut s, None, None);
            let out = out.unwrap();
            assert_eq!(
                out.command.flags,
                command_flags::ENABLED | command_flags::HOLD,
                "bad cycle {i}"
            );
            assert_eq!(out.command.cycle, 1, "the expected cycle is answered");
        }
        assert_eq!(s.state(), ServoState::Enabled);
        step(&mut s, None, None);
        assert_eq!(s.state(), ServoState::Faulted);
        assert_eq!(s.fault().0, FaultCause::MissingSamples);
        assert_eq!(
            step(&mut s, sample(5, 9), Some(LoopRequest::Enable)).1,
            Some(Ack::Faulted)
        );
        assert_eq!(
            step(&mut s, sample(6, 10), Some(LoopRequest::ResetFault)).1,
            Some(Ack::Done)
        );
        assert_eq!(s.state(), ServoState::Disabled);
    }

    fn gains(kappa: f64, eps: f64) -> CheckedParams {
        let law = servo().law;
        let p = law
            .params()
            .with("kappa", kappa)
            .and_then(|p| p.with("eps", eps));
        law.check(p.unwrap()).unwrap()
    }

    fn commit(g: CheckedParams, version: u64) -> Option<LoopRequest> {
        Some(LoopRequest::Gains {
            gains: g,
            version,
            trial_until_ns: None,
        })
    }

    fn trial(g: CheckedParams, version: u64, until: u64) -> Option<LoopRequest> {
        Some(LoopRequest::Gains {
            gains: g,
            version,
            trial_until_ns: Some(until),
        })
    }

    #[test]
    fn gains_change_at_the_cycle_boundary_and_are_reported_by_the_law() {
        let mut s = servo();
        step(&mut s, sample(0, 1), None);
        let g = gains(100.0, 0.005);
        assert_eq!(step(&mut s, sample(1, 2), commit(g, 1)).1, Some(Ack::Done));
        let f = s.gains_in_force();
        assert_eq!(
            (f.params, f.version, f.effective_cycle),
            (*g.params(), 1, 1)
        );
        assert_eq!((f.committed_version, f.trial_until_ns), (1, None));
        let (out, _) = step(&mut s, sample(2, 3), None);
        assert_eq!(out.unwrap().trace.gains_version, 1);
    }

    #[test]
    fn a_trial_holds_until_its_lease_and_the_first_cycle_at_its_end_is_back_on_the_committed_gains()
    {
        let mut s = servo();
        let committed = s.gains_in_force().params;
        step(&mut s, sample(0, 10), Some(LoopRequest::Enable));
        let g = gains(100.0, 0.005);
        let (out, ack) = step(&mut s, sample(1, 20), trial(g, 7, 50));
        assert_eq!(ack, Some(Ack::Done));
        let t = out.unwrap().trace;
        assert_eq!(
            (t.gains_version, t.flags & trace_flags::TRIAL),
            (7, trace_flags::TRIAL)
        );
        // Renewed at cycle 2 to 60: cycle 3 at 50 keeps it, cycle 4 at 59 too.
        assert_eq!(
            step(&mut s, sample(2, 30), Some(LoopRequest::Renew(60))).1,
            Some(Ack::Done)
        );
        for (c, now) in [(3, 50), (4, 59)] {
            let t = step(&mut s, sample(c, now), None).0.unwrap().trace;
            assert_eq!(t.gains_version, 7, "cycle {c}");
            assert_eq!(t.flags & trace_flags::REVERTED, 0);
        }
        let t = step(&mut s, sample(5, 60), None).0.unwrap().trace;
        assert_eq!(t.gains_version, 0, "the lease ends at 60");
        assert_eq!(
            t.flags & (trace_flags::TRIAL | trace_flags::REVERTED),
            trace_flags::REVERTED
        );
        assert_eq!(s.gains_in_force().params, committed);
        let (w, n) = s.withdrawals();
        assert_eq!(
            (w.map(|w| (w.cause, w.cycle)), n),
            (Some((RevertCause::LeaseLapsed, 5)), 1)
        );
        let t = step(&mut s, sample(6, 70), None).0.unwrap().trace;
        assert_eq!(t.flags & trace_flags::REVERTED, 0, "flagged once");
        assert_eq!(
            step(&mut s, sample(7, 80), Some(LoopRequest::Renew(200))).1,
            Some(Ack::NoTrial)
        );
        assert_eq!(
            step(&mut s, sample(8, 90), Some(LoopRequest::Release)).1,
            Some(Ack::NoTrial)
        );
    }

    #[test]
    fn a_trial_after_a_trial_falls_back_to_the_committed_gains_and_a_commit_ends_the_trial() {
        let mut s = servo();
        let start = gains(60.0, 0.01);
        s.start_on(start, 4).unwrap();
        step(&mut s, sample(0, 1), None);
        step(&mut s, sample(1, 2), trial(gains(100.0, 0.005), 5, 1000));
        step(&mut s, sample(2, 3), trial(gains(120.0, 0.005), 6, 1000));
        assert_eq!(
            step(&mut s, sample(3, 4), Some(LoopRequest::Release)).1,
            Some(Ack::Done)
        );
        let f = s.gains_in_force();
        assert_eq!(
            (f.params, f.version, f.committed_version),
            (*start.params(), 4, 4)
        );
        assert_eq!(
            s.withdrawals().0.map(|w| w.cause),
            Some(RevertCause::Released)
        );
        step(&mut s, sample(4, 5), trial(gains(100.0, 0.005), 7, 1000));
        let g = gains(80.0, 0.01);
        step(&mut s, sample(5, 6), commit(g, 8));
        let t = step(&mut s, sample(6, 2000), None).0.unwrap().trace;
        assert_eq!(
            (t.gains_version, t.flags & trace_flags::TRIAL),
            (8, 0),
            "committed: no lease"
        );
        assert_eq!(s.gains_in_force().params, *g.params());
    }

    #[test]
    fn the_guard_withdraws_a_chattering_trial_at_the_next_cycle_boundary() {
        let mut s = servo();
        step(&mut s, sample_at(0, 0.0), Some(LoopRequest::Enable));
        step(
            &mut s,
            sample_at(1, 0.0),
            trial(gains(500.0, 1e-4), 3, u64::MAX),
        );
        // A position flipping by 1 µm each cycle: σ swings through the boundary layer and the
        // switching force between ±κ, far past the guard's chatter limit.
        let mut tripped = None;
        for c in 2..100u64 {
            let y = if c % 2 == 0 { 1e-6 } else { -1e-6 };
            let t = step(&mut s, sample_at(c, y), None).0.unwrap().trace;
            if t.flags & trace_flags::REVERTED != 0 {
                tripped = Some((c, t));
                break;
            }
            assert_eq!(t.gains_version, 3);
        }
        let (c, t) = tripped.expect("the guard tripped");
        assert_eq!((t.gains_version, t.state), (0, ServoState::Enabled as u32));
        let w = s.withdrawals().0.unwrap();
        assert_eq!((w.cause, w.cycle), (RevertCause::GuardChatter, c));
        assert!(w.value > s.p.guard.chatter_n, "{}", w.value);
        assert_eq!(s.state(), ServoState::Enabled);
    }

    fn sample_at(cycle: u64, y: f64) -> Option<EncoderSample> {
        sample(cycle, cycle + 1).map(|s| EncoderSample { position_m: y, ..s })
    }

    #[test]
    fn after_a_gap_the_law_is_stepped_through_the_missed_cycles() {
        let (mut a, mut b) = (servo(), servo());
        let mut u1 = 0.0;
        for s in [&mut a, &mut b] {
            step(s, sample_at(0, 0.0), Some(LoopRequest::Enable));
            u1 = step(s, sample_at(1, 1e-6), None).0.unwrap().command.force_n;
        }
        // `a` never sees cycles 2-4; `b` sees them on the line from cycle 1 to cycle 5.
        let (y1, y5) = (1e-6, 9e-6);
        let mut seen = Vec::new();
        for j in 0..3u64 {
            let y = y1 + (y5 - y1) * (j + 1) as f64 / 4.0;
            seen.push(step(&mut b, sample_at(2 + j, y), None).0.unwrap().trace);
        }
        let ua = step(&mut a, sample_at(5, y5), None)
            .0
            .unwrap()
            .command
            .force_n;
        // The cycles `a` never saw are traced as `b` saw them, flagged, with the held command.
        let missed: Vec<TraceSample> = a.take_missed().collect();
        assert_eq!(missed.len(), 3);
        for (m, s) in missed.iter().zip(&seen) {
            assert_eq!(m.cycle, s.cycle);
            assert_eq!(m.flags, s.flags | trace_flags::MISSED);
            assert_eq!(m.sliding.to_bits(), s.sliding.to_bits());
            assert_eq!(m.e_m.to_bits(), s.e_m.to_bits());
            assert_eq!(m.u_n.to_bits(), u1.to_bits());
        }
        assert!(a.take_missed().next().is_none(), "taken once");
        let ub = step(&mut b, sample_at(5, y5), None)
            .0
            .unwrap()
            .command
            .force_n;
        assert_eq!(ua.to_bits(), ub.to_bits(), "{ua} {ub}");
    }

    #[test]
    fn the_missed_cycles_before_a_gains_change_ran_with_the_gains_before_it() {
        let (mut a, mut b) = (servo(), servo());
        for s in [&mut a, &mut b] {
            step(s, sample_at(0, 0.0), Some(LoopRequest::Enable));
            step(s, sample_at(1, 1e-6), None);
        }
        // `a` never sees cycles 2-4, and its gains change comes with cycle 5's sample; `b`
        // sees them all on the same line and gets the change at cycle 5 too.
        let (y1, y5) = (1e-6, 9e-6);
        let mut seen = Vec::new();
        for j in 0..3u64 {
            let y = y1 + (y5 - y1) * (j + 1) as f64 / 4.0;
            seen.push(step(&mut b, sample_at(2 + j, y), None).0.unwrap().trace);
        }
        let g = gains(100.0, 0.005);
        let ta = step(&mut a, sample_at(5, y5), commit(g, 1))
            .0
            .unwrap()
            .trace;
        let missed: Vec<TraceSample> = a.take_missed().collect();
        assert_eq!(missed.len(), 3);
        for (m, s) in missed.iter().zip(&seen) {
            assert_eq!((m.cycle, m.gains_version), (s.cycle, 0));
            assert_eq!(m.sliding.to_bits(), s.sliding.to_bits());
        }
        let tb = step(&mut b, sample_at(5, y5), commit(g, 1))
            .0
            .unwrap()
            .trace;
        assert_eq!((ta.gains_version, tb.gains_version), (1, 1));
        assert_eq!(ta.u_n.to_bits(), tb.u_n.to_bits(), "{} {}", ta.u_n, tb.u_n);
    }

    #[test]
    fn a_scan_goes_forth_and_back_from_the_setpoint_and_is_refused_past_the_position_limit() {
        let mut s = servo();
        let y0 = 0.05;
        step(&mut s, sample_at(0, y0), Some(LoopRequest::Enable));
        let spec = control::scan::ScanSpec {
            idle_s: 0.01,
            ad_s: 0.01,
            scan_s: 0.02,
            hold_s: 0.01,
            accel_mps2: 10.0,
        };
        let scan = ScanProfile::new(spec).unwrap();
        assert_eq!(
            step(&mut s, sample_at(1, y0), Some(LoopRequest::Scan(scan))).1,
            Some(Ack::Done)
        );
        assert_eq!(
            step(&mut s, sample_at(2, y0), Some(LoopRequest::Scan(scan))).1,
            Some(Ack::Busy)
        );
        let n = (scan.total_s() * 5000.0).round() as u64;
        let mut far = y0;
        let mut last = None;
        // Cycle 100 (mid-scan) is never seen: its record is still flagged as in the scan.
        for k in (3..n + 10).filter(|&k| k != 100) {
            let t = step(&mut s, sample_at(k, y0), None).0.unwrap().trace;
            if k == 101 {
                let missed: Vec<TraceSample> = s.take_missed().collect();
                assert_eq!(missed.len(), 1);
                assert_eq!(
                    missed[0].flags,
                    trace_flags::MISSED | trace_flags::PROFILE_ACTIVE
                );
            }
            far = far.max(t.r_m);
            last = Some(t);
        }
        assert!((far - (y0 + scan.stroke_m())).abs() < 1e-12, "{far}");
        let last = last.unwrap();
        assert_eq!(last.flags & trace_flags::PROFILE_ACTIVE, 0);
        assert!(
            (last.r_m - y0).abs() < 1e-12,
            "back at the start: {}",
            last.r_m
        );
        let long = ScanProfile::new(control::scan::ScanSpec {
            scan_s: 1e3,
            ..spec
        })
        .unwrap();
        assert_eq!(
            step(&mut s, sample_at(n + 10, y0), Some(LoopRequest::Scan(long))).1,
            Some(Ack::MoveRefused)
        );
    }
}
