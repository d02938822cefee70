//! The experiment on the machine, over IPC: set the gains, wait for the ack, rest, move,
//! take the trace to the end of the performance window (every sample, sequence checked),
//! move back and let the stage settle. Works on either clock of the daemon.

use std::time::{Duration, Instant};

use control::ismc::IsmcGains;
use control::ismc::wafer_exchange::WaferExchange;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use ipc_types::{RequestKind, TraceSample};

use crate::experiment::{Experiment, Measured, Shape, cut};
use crate::ipc::Axis;
use crate::lease::Lease;
use crate::trials::{Failed, Trials, repeated};

/// Longest wait for the trace to reach a point of the experiment.
pub(crate) const PROGRESS_TIMEOUT: Duration = Duration::from_secs(30);

/// SCHED_FIFO priority of the tuner while it takes a trace: above any ordinary process, so
/// that a lockstep loop at full speed beside it cannot keep it off the CPU until its trace
/// buffer overflows, and below the servo loop (80) and the emulator (70).
const TRACE_PRIORITY: u8 = 10;

/// Settling at rest after the move back, before the next gains: s.
const SETTLE_S: f64 = 0.3;

/// The trace as the tuner takes it: drained whenever the tuner waits (in lockstep the
/// daemon runs far faster than real time), kept while an experiment is collected.
pub(crate) struct Tap {
    sub: Subscriber<ipc::Service, TraceSample, ()>,
    /// The newest sample seen.
    pub(crate) last: Option<TraceSample>,
    /// Samples kept while collecting.
    pub(crate) buf: Vec<TraceSample>,
    pub(crate) collecting: bool,
    /// Samples before this cycle are not kept (they may still be queued when the gains
    /// reply names the cycle the experiment starts).
    from: u64,
    /// The cycle the next kept sample must have.
    next: Option<u64>,
    /// Trace samples lost while collecting.
    pub(crate) lost: Option<String>,
    /// The lease of a session's trial gains, renewed while the trace is drained.
    pub(crate) lease: Option<Lease>,
}

impl Tap {
    /// The trace of `axis`, taken at [`TRACE_PRIORITY`].
    pub(crate) fn open(axis: &Axis) -> Result<Self, String> {
        raise_priority();
        Ok(Self {
            sub: axis.trace()?,
            last: None,
            buf: Vec::new(),
            collecting: false,
            from: 0,
            next: None,
            lost: None,
            lease: None,
        })
    }

    pub(crate) fn pump(&mut self) -> Result<(), String> {
        if let Some(l) = self.lease.as_mut() {
            l.tick();
        }
        while let Some(s) = self.sub.receive().map_err(|e| format!("trace: {e:?}"))? {
            let s = *s.payload();
            if self.collecting && s.cycle >= self.from {
                match self.buf.last_mut() {
                    Some(prev) if s.supersedes(prev) => *prev = s,
                    _ => {
                        self.expect(s.cycle);
                        self.buf.push(s);
                    }
                }
            }
            self.last = Some(s);
        }
        Ok(())
    }

    fn expect(&mut self, cycle: u64) {
        if let Some(n) = self.next.filter(|&n| n != cycle) {
            self.lost.get_or_insert(format!(
                "trace samples lost: cycle {cycle} came where {n} was due"
            ));
        }
        self.next = Some(cycle + 1);
    }

    /// Starts keeping samples.
    pub(crate) fn start(&mut self) {
        self.buf.clear();
        self.from = 0;
        self.next = None;
        self.lost = None;
        self.collecting = true;
    }

    /// Drops the kept samples before `cycle`; the first one kept must be `cycle`'s.
    pub(crate) fn keep_from(&mut self, cycle: u64) {
        self.from = cycle;
        self.buf.retain(|s| s.cycle >= cycle);
        match self.buf.first() {
            None => self.next = Some(cycle),
            Some(s) if s.cycle != cycle => {
                self.lost
                    .get_or_insert(format!("the trace sample of cycle {cycle} was lost"));
            }
            Some(_) => {}
        }
    }

    /// Pumps until `done` holds for the newest sample.
    pub(crate) fn wait_for(
        &mut self,
        axis: &str,
        what: &str,
        mut done: impl FnMut(&TraceSample) -> bool,
    ) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            self.pump()?;
            if self.last.as_ref().is_some_and(&mut done) {
                return Ok(());
            }
            if t0.elapsed() > PROGRESS_TIMEOUT {
                return Err(format!(
                    "axis {axis}: no {what} within {} s (last trace cycle {:?})",
                    PROGRESS_TIMEOUT.as_secs(),
                    self.last.map(|s| s.cycle)
                ));
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// The wafer-exchange experiment on a running daemon.
pub struct Live {
    trials: Trials,
    exp: WaferExchange,
    profile: Option<String>,
    period_s: f64,
    shape: Shape,
    /// The start cycle of the experiment's move until its window is taken.
    moving: Option<u64>,
}

impl Live {
    /// On `axis`, whose daemon runs at `rate_hz`, with the experiment's `shape`; the move
    /// is `exp`'s distance with the daemon's profile `profile` (its `default` if none). Moves the stage to 0 and lets it
    /// settle, so that every experiment starts at rest. With `reset_law`, each experiment
    /// starts with a disable and an enable, which reset the law's state: then every one
    /// starts where the simulation does, and J does not depend on the history of the gains
    /// (with κ near |f_d| the saturated integrator takes seconds to forget it). Only for an
    /// axis that a brake holds while disabled.
    pub fn new(
        axis: Axis,
        rate_hz: f64,
        shape: Shape,
        exp: WaferExchange,
        profile: Option<String>,
        reset_law: bool,
    ) -> Result<Self, String> {
        let mut live = Self {
            trials: Trials::open(axis, reset_law)?,
            exp,
            profile,
            period_s: 1.0 / rate_hz,
            shape,
            moving: None,
        };
        live.move_and_settle(0.0)?;
        Ok(live)
    }

    fn cycles(&self, s: f64) -> u64 {
        (s / self.period_s).round() as u64
    }

    /// A move, answered while the trace is drained; the cycle it starts.
    fn start_move(&mut self, target_m: f64) -> Result<u64, String> {
        let kind = RequestKind::Move;
        let Trials { axis, tap, .. } = &mut self.trials;
        let at = tap.last.map(|s| s.cycle);
        axis.command(kind, target_m, self.profile.as_deref(), &mut || tap.pump())
            .map(|(_, start)| start)
            .map_err(|e| format!("{kind:?} to {target_m} m (trace at cycle {at:?}): {e}"))
    }

    /// Moves to `target_m` and waits until the setpoint is at rest there and `SETTLE_S` more.
    fn move_and_settle(&mut self, target_m: f64) -> Result<(), String> {
        let name = self.trials.axis.name.clone();
        // A move of an experiment cut short ends first.
        if let Some(start) = self.moving.take() {
            self.trials.tap.wait_for(&name, "end of the move", |s| {
                s.cycle > start && s.v_mps == 0.0 && s.a_mps2 == 0.0
            })?;
        }
        let start = self.start_move(target_m)?;
        let settle = self.cycles(SETTLE_S);
        let mut rest_cycle = None;
        self.trials
            .tap
            .wait_for(&name, "settling after the move", |s| {
                let at_rest = s.v_mps == 0.0 && s.a_mps2 == 0.0 && s.r_m == target_m;
                if s.cycle >= start && at_rest {
                    let c = *rest_cycle.get_or_insert(s.cycle);
                    return s.cycle >= c + settle;
                }
                false
            })
    }

    /// One run; a disturbed one leaves the stage back at the start.
    fn attempt(&mut self, gains: IsmcGains) -> Result<Measured, Failed> {
        self.trials.begin()?;
        let result = self.collect(gains);
        self.trials.tap.collecting = false;
        if let Err(Failed::Disturbed(_)) = &result {
            // The stage may be anywhere in the move: back to the start first.
            self.move_and_settle(0.0).map_err(Failed::Fatal)?;
        }
        result
    }

    fn collect(&mut self, gains: IsmcGains) -> Result<Measured, Failed> {
        let params = crate::ipc::ismc_params(gains);
        let reply = self.trials.trial(params)?;
        let c = reply.effective_cycle;
        self.trials.tap.keep_from(c);
        let pre_roll = self.cycles(self.exp.pre_roll_s);
        let name = self.trials.axis.name.clone();
        self.trials
            .tap
            .wait_for(&name, "pre-roll", |s| s.cycle >= c + pre_roll)
            .map_err(Failed::Fatal)?;
        let start = self
            .start_move(self.exp.distance_m)
            .map_err(|e| Failed::Fatal(format!("move refused: {e}")))?;
        self.moving = Some(start);
        let window = self.shape.window_len as u64;
        let shape = self.shape;
        // The window is at rest after the move.
        let m = self.trials.take(
            &params,
            |s| s.cycle >= start + window && s.v_mps == 0.0 && s.a_mps2 == 0.0,
            |buf| cut(buf, gains, reply.version, shape),
        )?;
        self.moving = None;
        self.move_and_settle(0.0).map_err(Failed::Fatal)?;
        Ok(m)
    }
}

impl Experiment for Live {
    fn run(&mut self, gains: IsmcGains) -> Result<Measured, String> {
        repeated(|| self.attempt(gains))
    }

    fn conclude(
        &mut self,
        best: IsmcGains,
        cost: f64,
        commit: bool,
    ) -> Result<Option<String>, String> {
        self.trials
            .conclude(crate::ipc::ismc_params(best), cost, commit)
            .map(Some)
    }
}

/// Runs the calling thread at [`TRACE_PRIORITY`], or says in one line why not.
fn raise_priority() {
    use thread_priority::unix::{
        RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    use thread_priority::{ThreadPriority, ThreadPriorityValue};
    let value = ThreadPriorityValue::try_from(TRACE_PRIORITY).expect("a valid priority");
    if let Err(e) = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        eprintln!(
            "tuner-client: SCHED_FIFO {TRACE_PRIORITY} refused ({e:?}): under load the trace may overflow and experiments be repeated"
        );
    }
}
