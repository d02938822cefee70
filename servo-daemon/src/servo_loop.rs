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

use std::sync::atomic::Ordering;

use control::Law;
use control::any_law::AnyLaw;
use control::law::{LawOutput, Setpoint};
use control::profile::{JerkLimitedMove, Scheduled};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::{
    ActuatorCommand, EncoderSample, FaultCause, ServoState, SetpointSample, TraceSample,
    command_flags, services::newest, trace_flags,
};

use crate::rt;
use crate::shared::{Ack, LoopRequest, Shared, store_f64};

/// The ports the loop uses, created on the loop thread before it starts.
pub struct LoopPorts {
    /// Encoder samples from the plant side.
    pub encoder: Subscriber<ipc::Service, EncoderSample, ()>,
    /// Commands to the plant side.
    pub command: ipc_types::services::CommandWriter,
    /// The external setpoint stream, if that is the source.
    pub setpoint: Option<Subscriber<ipc::Service, SetpointSample, ()>>,
}

/// What paces the loop.
#[derive(Debug, Clone, Copy)]
pub enum Clock {
    /// Absolute-time ticks on CLOCK_MONOTONIC.
    Realtime {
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
}

/// The servo state machine and the law: pure apart from its inputs, so tests can drive it.
pub struct Servo {
    p: ServoParams,
    law: AnyLaw,
    state: ServoState,
    expected: Option<u64>,
    bad_run: u32,
    stale_sp_run: u32,
    last_u: f64,
    hold: Setpoint,
    profile: Option<Scheduled<JerkLimitedMove>>,
    stream_sp: Option<SetpointSample>,
    fault: FaultCause,
    fault_cycle: u64,
    gains_version: u64,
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
            stale_sp_run: 0,
            last_u: p.safe_n,
            hold: Setpoint::default(),
            profile: None,
            stream_sp: None,
            fault: FaultCause::None,
            fault_cycle: 0,
            gains_version: 0,
        }
    }

    /// The state.
    pub fn state(&self) -> ServoState {
        self.state
    }

    /// The last fault and its cycle.
    pub fn fault(&self) -> (FaultCause, u64) {
        (self.fault, self.fault_cycle)
    }

    /// True while a move is being followed at `cycle`.
    pub fn profile_active(&self, cycle: u64) -> bool {
        self.profile.is_some_and(|p| cycle < p.end_k())
    }

    fn trip(&mut self, cause: FaultCause, cycle: u64) {
        self.state = ServoState::Faulted;
        self.fault = cause;
        self.fault_cycle = cycle;
        self.profile = None;
    }

    fn setpoint(&self, cycle: u64) -> Setpoint {
        if let Some(p) = &self.profile {
            if cycle >= p.start_k {
                return p.at(cycle);
            }
        }
        self.hold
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
                    Ack::Done
                }
            },
            LoopRequest::Move { target_m, limits } => {
                if self.state != ServoState::Enabled {
                    return Ack::NotEnabled;
                }
                if self.profile_active(cycle) {
                    return Ack::Busy;
                }
                let from = self.setpoint(cycle).position_m;
                match JerkLimitedMove::new(from, target_m, limits) {
                    Ok(m) => {
                        self.hold = Setpoint::hold(target_m);
                        self.profile = Some(Scheduled {
                            profile: m,
                            start_k: cycle,
                            period_s: self.p.period_s,
                        });
                        Ack::Done
                    }
                    // Limits and target were checked by the control plane.
                    Err(_) => Ack::NotEnabled,
                }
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
            LoopRequest::SetGains(g) => match self.law.set_ismc_gains(g) {
                Ok(()) => {
                    self.gains_version += 1;
                    Ack::Done
                }
                Err(_) => Ack::NoGains,
            },
        }
    }

    /// Version of the gains in force (0 = the configured ones).
    pub fn gains_version(&self) -> u64 {
        self.gains_version
    }

    /// Runs one cycle on the newest sample (if any) and a request (if any). Returns `None`
    /// while no plant has been seen (nothing to answer).
    pub fn cycle(
        &mut self,
        sample: Option<EncoderSample>,
        now_ns: u64,
        request: Option<LoopRequest>,
        stream: Option<SetpointSample>,
        verdict: &mut SampleVerdict,
    ) -> (Option<CycleOut>, Option<(Ack, u64)>) {
        let enabled = self.state == ServoState::Enabled;
        // The cycle to answer: a sample's own cycle, except that an out-of-sequence sample
        // is answered (with the held command) for the cycle the plant should be at.
        let (cycle, good, y, publish) = match sample {
            Some(s) => {
                let non_finite = !s.position_m.is_finite();
                let stale = now_ns.saturating_sub(s.timestamp_ns) > self.p.max_sample_age_ns;
                let (oos, gap) = match self.expected {
                    None => (false, 0),
                    Some(e) if s.cycle == e => (false, 0),
                    // A short forward gap: samples were lost, this one is good.
                    Some(e)
                        if s.cycle > e && s.cycle - e <= u64::from(self.p.max_bad_cycles) + 1 =>
                    {
                        (false, s.cycle - e)
                    }
                    Some(_) => (true, 0),
                };
                if enabled {
                    verdict.non_finite = non_finite;
                    verdict.out_of_sequence = oos;
                    verdict.stale = stale;
                    verdict.missed_count = gap;
                }
                let cycle = match (enabled && oos, self.expected) {
                    (true, Some(e)) => e,
                    _ => s.cycle,
                };
                (cycle, !(non_finite || oos || stale), s.position_m, true)
            }
            None => match self.expected {
                // Nothing to answer: the plant holds its period open (or its actuator holds
                // the last force) until the sample comes. Faulted, the safe command is
                // asserted anyway.
                Some(e) => {
                    verdict.missed = enabled;
                    (e, false, f64::NAN, self.state == ServoState::Faulted)
                }
                None => {
                    let ack = request.map(|r| (self.handle(r, 0, false, f64::NAN), 0));
                    return (None, ack);
                }
            },
        };
        if sample.is_some() {
            self.expected = Some(cycle.wrapping_add(1));
        }

        let ack = request.map(|r| (self.handle(r, cycle, good, y), cycle));

        if self.p.stream {
            if let Some(s) = stream {
                self.stream_sp = Some(s);
            }
        }
        let mut flags = 0;
        let mut sp = self.setpoint(cycle);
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

        let mut out = LawOutput::default();
        let mut cmd_flags = command_flags::SAFE;
        let mut u = self.p.safe_n;
        if self.state == ServoState::Enabled {
            if good {
                self.bad_run = 0;
                out = self.law.step(&sp, y);
                let p = &self.p;
                let cause = if !out.u_n.is_finite() {
                    Some(FaultCause::NonFiniteCommand)
                } else if y.abs() > p.position_limit_m {
                    Some(FaultCause::PositionLimit)
                } else if out.error_m.abs() > p.error_limit_m {
                    Some(FaultCause::ErrorLimit)
                } else if out.u_n.abs() > p.command_limit_n {
                    Some(FaultCause::CommandLimit)
                } else {
                    None
                };
                match cause {
                    Some(c) => self.trip(c, cycle),
                    None => {
                        u = out.u_n;
                        self.last_u = u;
                        cmd_flags = command_flags::ENABLED;
                    }
                }
            } else {
                flags |= trace_flags::BAD_SAMPLE;
                self.bad_run += 1;
                if self.bad_run > self.p.max_bad_cycles {
                    let cause = if verdict.non_finite {
                        FaultCause::NonFiniteSample
                    } else if verdict.out_of_sequence {
                        FaultCause::OutOfSequence
                    } else if verdict.stale {
                        FaultCause::StaleSamples
                    } else {
                        FaultCause::MissingSamples
                    };
                    self.trip(cause, cycle);
                } else {
                    u = self.last_u;
                    cmd_flags = command_flags::ENABLED | command_flags::HOLD;
                    out.u_n = u;
                }
            }
        }
        if self.state != ServoState::Enabled {
            out = LawOutput {
                error_m: sp.position_m - y,
                u_n: u,
                ..LawOutput::default()
            };
        }
        let command = ActuatorCommand {
            cycle,
            timestamp_ns: 0,
            force_n: u,
            flags: cmd_flags,
            reserved: 0,
        };
        let trace = TraceSample {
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
            flags,
        };
        (
            Some(CycleOut {
                command,
                trace,
                publish_command: publish || self.state == ServoState::Faulted,
            }),
            ack,
        )
    }

    /// The command to send on the way out: the safe command for the next cycle.
    pub fn safe_command(&self) -> ActuatorCommand {
        ActuatorCommand {
            cycle: self.expected.unwrap_or(0),
            timestamp_ns: rt::now_ns(),
            force_n: self.p.safe_n,
            flags: command_flags::SAFE,
            reserved: 0,
        }
    }
}

/// Cycles of start-up, counted from the first encoder sample, before the allocation counter
/// is armed. From the first sample on, not from the start: iceoryx2 sets up a port's
/// connection to a new publisher (allocating) on the receiving thread, so a plant that starts
/// after the daemon is connected by the loop itself.
pub const WARM_UP_CYCLES: u64 = 1000;

/// Runs the loop until `shared.stop` is set, then outputs the safe command.
pub fn run(ports: &LoopPorts, clock: Clock, servo: &mut Servo, shared: &Shared) {
    let tele = &shared.tele;
    let mut next_deadline = rt::now_ns();
    if let Clock::Realtime { period_ns } = clock {
        next_deadline += period_ns;
    }
    let mut cycles: u64 = 0;
    // The cycle count at which the allocation counter is armed, once a sample has come.
    let mut arm_at: Option<u64> = None;
    // Lockstep: (cycle, wake-up time, write time) of the last command an Enabled cycle wrote.
    let mut sent: Option<(u64, u64, u64)> = None;
    while !shared.stop.load(Ordering::Relaxed) {
        // 1. Wait.
        let (woke, sample, latency_ns, overrun) = match clock {
            Clock::Realtime { period_ns } => {
                rt::sleep_until(next_deadline);
                let woke = rt::now_ns();
                let latency = woke.saturating_sub(next_deadline);
                next_deadline += period_ns;
                let mut overrun = false;
                if woke >= next_deadline {
                    // Resynchronise on the grid; never try to catch up.
                    overrun = true;
                    let behind = (woke - next_deadline) / period_ns + 1;
                    next_deadline += behind * period_ns;
                }
                (woke, newest(&ports.encoder), Some(latency), overrun)
            }
            Clock::Lockstep {
                timeout_ns,
                spin_ns,
                sleep_ns,
            } => {
                let start = rt::now_ns();
                let mut got = None;
                loop {
                    if let Some(s) = newest(&ports.encoder) {
                        got = Some(s);
                        break;
                    }
                    let t = rt::now_ns();
                    if t - start > timeout_ns || shared.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    if t - start >= spin_ns {
                        rt::sleep_until(t + sleep_ns);
                    } else {
                        std::hint::spin_loop();
                    }
                }
                let woke = rt::now_ns();
                let latency = got.map(|s: EncoderSample| woke.saturating_sub(s.timestamp_ns));
                // The plant answers command k with sample k + 1.
                if let (Some(s), Some((k, woke_k, written))) = (got, sent.take()) {
                    if s.cycle == k.wrapping_add(1) {
                        tele.round_trip.record(woke.saturating_sub(written));
                        tele.lockstep_cycle.record(woke.saturating_sub(woke_k));
                    }
                }
                (woke, got, latency, false)
            }
        };
        // 2. The request of this cycle boundary, the stream setpoint.
        let request = shared.mailbox.pop();
        let stream = ports.setpoint.as_ref().and_then(newest);
        // 3. Check, set point, law.
        let mut v = SampleVerdict::default();
        let (out, ack) = servo.cycle(sample, woke, request.map(|(_, r)| r), stream, &mut v);
        // 4. Publish.
        if let Some(mut out) = out {
            let t = rt::now_ns();
            out.command.timestamp_ns = t;
            out.trace.timestamp_ns = t;
            if overrun {
                out.trace.flags |= trace_flags::OVERRUN;
            }
            if out.publish_command {
                ports.command.write(out.command);
                if out.command.flags & command_flags::ENABLED != 0 {
                    sent = Some((out.command.cycle, woke, t));
                }
            }
            // Telemetry leaves through a lock-free queue; the trace thread publishes it.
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
        if let (Some((seq, _)), Some((a, cyc))) = (request, ack) {
            // Before the Release below, so whoever sees the ack sees the version it made.
            tele.gains_version
                .store(servo.gains_version(), Ordering::Relaxed);
            shared.ack_cycle.store(cyc, Ordering::Relaxed);
            shared.ack.store(a as u32, Ordering::Relaxed);
            shared.ack_seq.store(seq, Ordering::Release);
        }
        // 5. Statistics.
        cycles += 1;
        if sample.is_some() && arm_at.is_none() {
            arm_at = Some(cycles + WARM_UP_CYCLES);
        }
        if arm_at == Some(cycles) {
            // Start-up is over (ports connected to the plant, caches warm): from here on
            // every allocation of this thread is counted and reported.
            crate::alloc::set_loop_thread(true);
        }
        let done = rt::now_ns();
        if let Some(l) = latency_ns {
            tele.latency.record(l);
        }
        tele.compute.record(done.saturating_sub(woke));
        tele.cycles.store(cycles, Ordering::Relaxed);
        tele.state.store(servo.state() as u32, Ordering::Relaxed);
        let (cause, at) = servo.fault();
        tele.last_fault.store(cause as u32, Ordering::Relaxed);
        tele.fault_cycle.store(at, Ordering::Relaxed);
        let add = |a: &std::sync::atomic::AtomicU64, on: bool| {
            if on {
                a.fetch_add(1, Ordering::Relaxed);
            }
        };
        add(&tele.overruns, overrun);
        add(&tele.missed, v.missed);
        if v.missed_count > 0 {
            tele.missed.fetch_add(v.missed_count, Ordering::Relaxed);
        }
        add(&tele.late, v.stale);
        add(&tele.out_of_sequence, v.out_of_sequence);
        add(&tele.non_finite, v.non_finite);
        add(&tele.stale_setpoints, v.stale_setpoint);
    }
    // Safe command, then out.
    ports.command.write(servo.safe_command());
    tele.state
        .store(ServoState::Disabled as u32, Ordering::Relaxed);
}
