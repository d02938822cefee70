//! The experiment on the machine, over IPC: set the gains, wait for the ack, rest, move,
//! take the trace to the end of the performance window (every sample, sequence checked),
//! move back and let the stage settle. Works on either clock of the daemon.

use std::time::{Duration, Instant};

use control::ismc::IsmcGains;
use control::ismc::wafer_exchange::WaferExchange;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use ipc_types::{GainsOp, GainsRequest, RequestKind, RevertCause, TraceSample};

use crate::experiment::{CutError, Experiment, Measured, Shape, cut};
use crate::ipc::{Axis, idle, reason};
use crate::lease::Lease;

/// Runs of one experiment that were disturbed (trace samples lost, commands not applied as
/// computed) before it gives up: a host that stalls a few times a minute disturbs one run
/// in several (a run lasts about a second), one that disturbs this many in a row cannot
/// tune.
const ATTEMPTS: usize = 10;

/// Longest wait for the trace to reach a point of the experiment.
const PROGRESS_TIMEOUT: Duration = Duration::from_secs(30);

/// SCHED_FIFO priority of the tuner while it takes a trace: above any ordinary process, so
/// that a lockstep loop at full speed beside it cannot keep it off the CPU until its trace
/// buffer overflows, and below the servo loop (80) and the emulator (70).
const TRACE_PRIORITY: u8 = 10;

/// Settling at rest after the move back, before the next gains: s.
const SETTLE_S: f64 = 0.3;

/// How long a request refused for want of a good sample is asked again, and how often.
const RETRY: (Duration, Duration) = (Duration::from_secs(1), Duration::from_millis(10));

/// The trace as the tuner takes it: drained whenever the tuner waits (in lockstep the
/// daemon runs far faster than real time), kept while an experiment is collected.
pub(crate) struct Tap {
    sub: Subscriber<ipc::Service, TraceSample, ()>,
    /// The newest sample seen.
    last: Option<TraceSample>,
    /// Samples kept while collecting.
    pub(crate) buf: Vec<TraceSample>,
    collecting: bool,
    /// Samples before this cycle are not kept (they may still be queued when the gains
    /// reply names the cycle the experiment starts).
    from: u64,
    /// The cycle the next kept sample must have.
    next: Option<u64>,
    /// Trace samples lost while collecting.
    pub(crate) lost: Option<String>,
    /// The lease of a session's trial gains, renewed while the trace is drained.
    lease: Option<Lease>,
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

/// Why one run of the experiment failed.
enum Failed {
    /// It was disturbed: run it again.
    Disturbed(String),
    /// It cannot succeed.
    Fatal(String),
}

/// The experiment on a running daemon.
pub struct Live {
    axis: Axis,
    tap: Tap,
    exp: WaferExchange,
    profile: Option<String>,
    period_s: f64,
    shape: Shape,
    /// The start cycle of the experiment's move until its window is taken.
    moving: Option<u64>,
    /// Disable and enable the loop before each experiment.
    reset_law: bool,
    /// Experiments run again because they were disturbed.
    pub repeats: usize,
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
        let mut tap = Tap::open(&axis)?;
        tap.lease = Some(Lease::new(&axis, crate::lease::LEASE_MS)?);
        let mut live = Self {
            axis,
            tap,
            exp,
            profile,
            period_s: 1.0 / rate_hz,
            shape,
            moving: None,
            reset_law,
            repeats: 0,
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
        let tap = &mut self.tap;
        let at = tap.last.map(|s| s.cycle);
        self.axis
            .command(kind, target_m, self.profile.as_deref(), &mut || tap.pump())
            .map(|(_, start)| start)
            .map_err(|e| format!("{kind:?} to {target_m} m (trace at cycle {at:?}): {e}"))
    }

    /// Moves to `target_m` and waits until the setpoint is at rest there and `SETTLE_S` more.
    fn move_and_settle(&mut self, target_m: f64) -> Result<(), String> {
        // A move of an experiment cut short ends first.
        if let Some(start) = self.moving.take() {
            self.tap.wait_for(&self.axis.name, "end of the move", |s| {
                s.cycle > start && s.v_mps == 0.0 && s.a_mps2 == 0.0
            })?;
        }
        let start = self.start_move(target_m)?;
        let settle = self.cycles(SETTLE_S);
        let mut rest_cycle = None;
        self.tap
            .wait_for(&self.axis.name, "settling after the move", |s| {
                let at_rest = s.v_mps == 0.0 && s.a_mps2 == 0.0 && s.r_m == target_m;
                if s.cycle >= start && at_rest {
                    let c = *rest_cycle.get_or_insert(s.cycle);
                    return s.cycle >= c + settle;
                }
                false
            })
    }

    /// A state request, answered while the trace is drained. An enable that finds no good
    /// sample (the host stalled at that cycle) is asked again, for up to a second.
    fn request(&mut self, kind: RequestKind) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            let tap = &mut self.tap;
            match self.axis.command(kind, 0.0, None, &mut || tap.pump()) {
                Ok(_) => return Ok(()),
                Err(e) if e.contains("no good encoder sample") && t0.elapsed() < RETRY.0 => {
                    std::thread::sleep(RETRY.1);
                }
                Err(e) => return Err(format!("{kind:?} refused: {e}")),
            }
        }
    }

    /// One run, collecting from before the gains request so that no sample of the cycle
    /// they take effect can slip by.
    fn attempt(&mut self, gains: IsmcGains) -> Result<Measured, Failed> {
        self.tap.pump().map_err(Failed::Fatal)?;
        self.tap.start();
        let result = self.collect(gains);
        self.tap.collecting = false;
        result
    }

    fn collect(&mut self, gains: IsmcGains) -> Result<Measured, Failed> {
        if self.reset_law {
            for kind in [RequestKind::Disable, RequestKind::Enable] {
                self.request(kind).map_err(Failed::Fatal)?;
            }
        }
        let tap = &mut self.tap;
        let lease_ms = tap
            .lease
            .as_ref()
            .map_or(crate::lease::LEASE_MS, Lease::lease_ms);
        let req = GainsRequest::trial(crate::ipc::ismc_params(gains), lease_ms).by("tuner-client");
        let reply = self.axis.gains(req, &mut || tap.pump()).map_err(|e| {
            Failed::Fatal(format!(
                "gains κ = {}, ε = {} refused: {e}",
                gains.kappa(),
                gains.eps()
            ))
        })?;
        if let Some(l) = self.tap.lease.as_mut() {
            l.started();
        }
        let c = reply.effective_cycle;
        self.tap.keep_from(c);
        let pre_roll = self.cycles(self.exp.pre_roll_s);
        self.tap
            .wait_for(&self.axis.name, "pre-roll", |s| s.cycle >= c + pre_roll)
            .map_err(Failed::Fatal)?;
        let start = self
            .start_move(self.exp.distance_m)
            .map_err(|e| Failed::Fatal(format!("move refused: {e}")))?;
        self.moving = Some(start);
        let window = self.shape.window_len as u64;
        let t0 = Instant::now();
        loop {
            self.tap.pump().map_err(Failed::Fatal)?;
            if let Some(lost) = self.tap.lost.take() {
                return Err(Failed::Disturbed(lost));
            }
            // The window is at rest after the move: cutting (a scan of the whole trace) waits
            // until the newest sample could end it.
            let ready = self
                .tap
                .last
                .is_some_and(|s| s.cycle >= start + window && s.v_mps == 0.0 && s.a_mps2 == 0.0);
            let result = if ready {
                cut(&self.tap.buf, gains, reply.version, self.shape)
            } else {
                Err(CutError::Incomplete(
                    "the move did not end within the trace",
                ))
            };
            match result {
                Ok(m) => {
                    self.tap.collecting = false;
                    self.moving = None;
                    self.move_and_settle(0.0).map_err(Failed::Fatal)?;
                    return Ok(m);
                }
                Err(CutError::Disturbed(m)) => return Err(Failed::Disturbed(m)),
                Err(CutError::Withdrawn(c)) => return Err(self.withdrawn(gains, c)),
                Err(CutError::Invalid(m)) => return Err(Failed::Fatal(m)),
                Err(CutError::Incomplete(m)) if t0.elapsed() > PROGRESS_TIMEOUT => {
                    return Err(Failed::Fatal(format!(
                        "axis {}: {m} within {} s",
                        self.axis.name,
                        PROGRESS_TIMEOUT.as_secs()
                    )));
                }
                Err(CutError::Incomplete(_)) => std::thread::sleep(Duration::from_micros(200)),
            }
        }
    }
}

impl Live {
    /// What a withdrawal of the trial at `cycle` means for the session: a lapsed lease (the
    /// host stalled the tuner past it) is a disturbance; a guard trip ends the session, as
    /// the gains it would try next are as unsafe.
    fn withdrawn(&self, gains: IsmcGains, cycle: u64) -> Failed {
        let st = match self.axis.status_now() {
            Ok(s) => s,
            Err(e) => return Failed::Fatal(e),
        };
        let cause = RevertCause::try_from(st.last_revert).unwrap_or(RevertCause::None);
        let what = format!(
            "the daemon withdrew the trial κ = {}, ε = {} at cycle {cycle} ({})",
            gains.kappa(),
            gains.eps(),
            cause.name()
        );
        match cause {
            RevertCause::LeaseLapsed => {
                Failed::Disturbed(format!("{what}: the tuner was held up past its lease"))
            }
            _ => Failed::Fatal(format!(
                "{what}; the committed gains v{} are in force",
                st.committed_version
            )),
        }
    }

    /// Ends the session's trials: offers the best gains, then commits them or goes back to
    /// the committed ones. Returns what is in force, in words.
    pub fn conclude(&mut self, best: IsmcGains, cost: f64, commit: bool) -> Result<String, String> {
        let tap = &mut self.tap;
        let offer = GainsRequest {
            cost,
            ..GainsRequest::with_params(GainsOp::Offer, crate::ipc::ismc_params(best))
        }
        .by("tuner-client tune");
        self.axis.gains(offer, &mut || tap.pump())?;
        let op = match commit {
            true => GainsOp::Commit,
            false => GainsOp::Release,
        };
        if let Some(l) = self.tap.lease.as_mut() {
            l.active = false;
        }
        let r = self
            .axis
            .gains_reply(GainsRequest::of(op).by("tuner-client tune"), &mut idle)?;
        match (commit, r.accepted) {
            (true, 1) => Ok(reason(&r.message)),
            (true, _) => Err(format!("commit refused: {}", reason(&r.message))),
            // Released, or withdrawn already: the committed gains are in force either way.
            (false, _) => Ok(format!(
                "committed gains v{} in force; the best offered: `tuner-client gains commit` commits them",
                r.committed_version
            )),
        }
    }
}

impl Drop for Live {
    /// A session that ends early (an error) gives its trial back at once rather than at the
    /// lease's end.
    fn drop(&mut self) {
        if self.tap.lease.as_ref().is_some_and(|l| l.active) {
            let _ = self.axis.gains_reply(
                GainsRequest::of(GainsOp::Release).by("tuner-client"),
                &mut idle,
            );
        }
    }
}

impl Experiment for Live {
    fn run(&mut self, gains: IsmcGains) -> Result<Measured, String> {
        let mut why = String::new();
        for _ in 0..ATTEMPTS {
            match self.attempt(gains) {
                Ok(m) => return Ok(m),
                Err(Failed::Fatal(e)) => return Err(e),
                Err(Failed::Disturbed(d)) => {
                    eprintln!("tuner-client: repeating the experiment: {d}");
                    self.repeats += 1;
                    why = d;
                    // The stage may be anywhere in the move: back to the start first.
                    self.move_and_settle(0.0)?;
                }
            }
        }
        Err(format!(
            "{ATTEMPTS} runs in a row disturbed (last: {why}); is the machine overloaded? (`tuner-client status` counts missed samples and late commands)"
        ))
    }
    fn conclude(
        &mut self,
        best: IsmcGains,
        cost: f64,
        commit: bool,
    ) -> Result<Option<String>, String> {
        Live::conclude(self, best, cost, commit).map(Some)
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
