//! The experiment on the machine, over IPC: set the gains, wait for the ack, rest, move,
//! take the trace to the end of the performance window (every sample, sequence checked),
//! move back and let the stage settle. Works on either clock of the daemon.

use std::time::{Duration, Instant};

use control::ismc::IsmcGains;
use control::wafer_exchange::WaferExchange;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ipc;
use ipc_types::{GainsRequest, RequestKind, TraceSample};

use crate::experiment::{CutError, Experiment, Measured, cut};
use crate::ipc::Axis;

/// Runs of one experiment that lost trace samples before it gives up.
const ATTEMPTS: usize = 3;

/// Longest wait for the trace to reach a point of the experiment.
const PROGRESS_TIMEOUT: Duration = Duration::from_secs(30);

/// Settling at rest after the move back, before the next gains: s.
const SETTLE_S: f64 = 0.3;

/// The trace as the tuner takes it: drained whenever the tuner waits (in lockstep the
/// daemon runs far faster than real time), kept while an experiment is collected.
struct Tap {
    sub: Subscriber<ipc::Service, TraceSample, ()>,
    /// The newest sample seen.
    last: Option<TraceSample>,
    /// Samples kept while collecting.
    buf: Vec<TraceSample>,
    collecting: bool,
    /// Samples before this cycle are not kept (they may still be queued when the gains
    /// reply names the cycle the experiment starts).
    from: u64,
    /// The cycle the next kept sample must have.
    next: Option<u64>,
    /// A gap seen while collecting.
    lost: Option<String>,
}

impl Tap {
    fn pump(&mut self) -> Result<(), String> {
        while let Some(s) = self.sub.receive().map_err(|e| format!("trace: {e:?}"))? {
            let s = *s.payload();
            if self.collecting && s.cycle >= self.from {
                self.expect(s.cycle);
                self.buf.push(s);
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
    fn start(&mut self) {
        self.buf.clear();
        self.from = 0;
        self.next = None;
        self.lost = None;
        self.collecting = true;
    }

    /// Drops the kept samples before `cycle`; the first one kept must be `cycle`'s.
    fn keep_from(&mut self, cycle: u64) {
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
    fn wait_for(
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
    /// Trace samples were lost: run it again.
    Lost(String),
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
    /// Experiments run again because trace samples were lost.
    pub repeats: usize,
}

impl Live {
    /// On `axis`, whose daemon runs at `rate_hz`; the move is `exp`'s distance with the
    /// daemon's profile `profile` (its `default` if none). Moves the stage to 0 and lets it
    /// settle, so that every experiment starts at rest.
    pub fn new(
        axis: Axis,
        rate_hz: f64,
        exp: WaferExchange,
        profile: Option<String>,
    ) -> Result<Self, String> {
        let tap = Tap {
            sub: axis.trace()?,
            last: None,
            buf: Vec::new(),
            collecting: false,
            from: 0,
            next: None,
            lost: None,
        };
        let mut live = Self {
            axis,
            tap,
            exp,
            profile,
            period_s: 1.0 / rate_hz,
            repeats: 0,
        };
        live.move_and_settle(0.0)?;
        Ok(live)
    }

    fn cycles(&self, s: f64) -> u64 {
        (s / self.period_s).round() as u64
    }

    /// A control request, answered while the trace is drained.
    fn command(&mut self, kind: RequestKind, target_m: f64) -> Result<String, String> {
        let tap = &mut self.tap;
        let at = tap.last.map(|s| s.cycle);
        self.axis
            .command(kind, target_m, self.profile.as_deref(), &mut || tap.pump())
            .map_err(|e| format!("{kind:?} to {target_m} m (trace at cycle {at:?}): {e}"))
    }

    /// Moves to `target_m` and waits until the setpoint is at rest there and `SETTLE_S` more.
    fn move_and_settle(&mut self, target_m: f64) -> Result<(), String> {
        // A move in progress (an experiment cut short) ends first: the setpoint at rest for
        // a few cycles (a move's first sample is at rest too).
        let mut rest_run = 0;
        self.tap
            .wait_for(&self.axis.name, "end of the move in progress", |s| {
                rest_run = if s.v_mps == 0.0 && s.a_mps2 == 0.0 {
                    rest_run + 1
                } else {
                    0
                };
                rest_run >= 10
            })?;
        let before = self.tap.last.map(|s| s.profile_start_cycle);
        self.command(RequestKind::Move, target_m)?;
        let settle = self.cycles(SETTLE_S);
        let mut rest_cycle = None;
        self.tap
            .wait_for(&self.axis.name, "settling after the move", |s| {
                let at_rest = s.v_mps == 0.0 && s.a_mps2 == 0.0 && s.r_m == target_m;
                if Some(s.profile_start_cycle) != before && at_rest {
                    let c = *rest_cycle.get_or_insert(s.cycle);
                    return s.cycle >= c + settle;
                }
                false
            })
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
        let tap = &mut self.tap;
        let reply = self
            .axis
            .gains(GainsRequest::set(gains.kappa, gains.eps), &mut || {
                tap.pump()
            })
            .map_err(|e| {
                Failed::Fatal(format!(
                    "gains κ = {}, ε = {} refused: {e}",
                    gains.kappa, gains.eps
                ))
            })?;
        let c = reply.effective_cycle;
        self.tap.keep_from(c);
        let pre_roll = self.cycles(self.exp.pre_roll_s);
        self.tap
            .wait_for(&self.axis.name, "pre-roll", |s| s.cycle >= c + pre_roll)
            .map_err(Failed::Fatal)?;
        self.command(RequestKind::Move, self.exp.distance_m)
            .map_err(|e| Failed::Fatal(format!("move refused: {e}")))?;
        let window_len = self.exp.window_samples(self.period_s);
        let t0 = Instant::now();
        loop {
            self.tap.pump().map_err(Failed::Fatal)?;
            if let Some(lost) = self.tap.lost.take() {
                return Err(Failed::Lost(lost));
            }
            match cut(&self.tap.buf, gains, reply.version, window_len) {
                Ok(m) => {
                    self.tap.collecting = false;
                    self.move_and_settle(0.0).map_err(Failed::Fatal)?;
                    return Ok(m);
                }
                Err(CutError::Gap(m)) => return Err(Failed::Lost(m)),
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

impl Experiment for Live {
    fn run(&mut self, gains: IsmcGains) -> Result<Measured, String> {
        let mut why = String::new();
        for _ in 0..ATTEMPTS {
            match self.attempt(gains) {
                Ok(m) => return Ok(m),
                Err(Failed::Fatal(e)) => return Err(e),
                Err(Failed::Lost(lost)) => {
                    eprintln!("tuner-client: repeating the experiment: {lost}");
                    self.repeats += 1;
                    why = lost;
                    // The stage may be anywhere in the move: back to the start first.
                    self.move_and_settle(0.0)?;
                }
            }
        }
        Err(format!(
            "trace samples lost in {ATTEMPTS} runs in a row (last: {why}); is the machine overloaded?"
        ))
    }
}
