//! A tuning session's hold on the daemon, whatever the law and the experiment: the trace it
//! takes, the law's reset before each run, the trial gains under their lease, what a
//! withdrawal of them means, the end of the session (offer, then commit or release), and
//! the repeats of a disturbed run.

use std::time::{Duration, Instant};

use ipc_types::{
    GainsOp, GainsReply, GainsRequest, ParamSet, Refusal, RequestKind, RevertCause, TraceSample,
};

use crate::experiment::CutError;
use crate::ipc::{Axis, idle, reason, show};
use crate::lease::{LEASE_MS, Lease};
use crate::live::{PROGRESS_TIMEOUT, Tap};

/// Runs of one experiment that were disturbed (trace samples lost, commands not applied as
/// computed) before it gives up: a host that stalls a few times a minute disturbs one run
/// in several (a run lasts about a second), one that disturbs this many in a row cannot
/// tune.
const ATTEMPTS: usize = 10;

/// How long a request refused for want of a good sample is asked again, and how often.
const RETRY: (Duration, Duration) = (Duration::from_secs(1), Duration::from_millis(10));

/// Why one run of an experiment failed.
pub(crate) enum Failed {
    /// It was disturbed: run it again.
    Disturbed(String),
    /// It cannot succeed.
    Fatal(String),
}

/// Runs `attempt` until it is not disturbed, at most [`ATTEMPTS`] times, saying why each
/// disturbed run is repeated.
pub(crate) fn repeated<T>(mut attempt: impl FnMut() -> Result<T, Failed>) -> Result<T, String> {
    let mut why = String::new();
    for _ in 0..ATTEMPTS {
        match attempt() {
            Ok(m) => return Ok(m),
            Err(Failed::Fatal(e)) => return Err(e),
            Err(Failed::Disturbed(d)) => {
                eprintln!("tuner-client: repeating the experiment: {d}");
                why = d;
            }
        }
    }
    Err(format!(
        "{ATTEMPTS} runs in a row disturbed (last: {why}); is the machine overloaded? (`tuner-client status` counts missed samples and late commands)"
    ))
}

/// The session on a running daemon.
pub(crate) struct Trials {
    pub(crate) axis: Axis,
    pub(crate) tap: Tap,
    /// Disable and enable the loop before each run.
    reset_law: bool,
}

impl Trials {
    /// On `axis`; with `reset_law`, each run starts with a disable and an enable, which reset
    /// the law's state (only for an axis that a brake holds while disabled).
    pub(crate) fn open(axis: Axis, reset_law: bool) -> Result<Self, String> {
        let mut tap = Tap::open(&axis)?;
        tap.lease = Some(Lease::new(&axis, LEASE_MS)?);
        Ok(Self {
            axis,
            tap,
            reset_law,
        })
    }

    /// A state request, answered while the trace is drained. An enable that finds no good
    /// sample (the host stalled at that cycle) is asked again, for up to a second.
    pub(crate) fn request(&mut self, kind: RequestKind) -> Result<(), String> {
        let t0 = Instant::now();
        loop {
            let tap = &mut self.tap;
            let r = self
                .axis
                .command_reply(kind, 0.0, None, &mut || tap.pump())?;
            match Refusal::try_from(r.refusal) {
                Ok(Refusal::None) => return Ok(()),
                Ok(Refusal::NoSample) if t0.elapsed() < RETRY.0 => std::thread::sleep(RETRY.1),
                _ => return Err(format!("{kind:?} refused: {}", reason(&r.message))),
            }
        }
    }

    /// Starts a run: keeps the trace from now (before the gains request, so that no sample
    /// of the cycle they take effect can slip by), then resets the law if asked.
    pub(crate) fn begin(&mut self) -> Result<(), Failed> {
        self.tap.pump().map_err(Failed::Fatal)?;
        self.tap.start();
        if self.reset_law {
            for kind in [RequestKind::Disable, RequestKind::Enable] {
                self.request(kind).map_err(Failed::Fatal)?;
            }
        }
        Ok(())
    }

    /// Puts `params` on trial under the session's lease; the reply names the cycle they
    /// take effect and their version.
    pub(crate) fn trial(&mut self, params: ParamSet) -> Result<GainsReply, Failed> {
        let tap = &mut self.tap;
        let lease_ms = tap.lease.as_ref().map_or(LEASE_MS, Lease::lease_ms);
        let req = GainsRequest::trial(params, lease_ms).by("tuner-client");
        let reply = self
            .axis
            .gains(req, &mut || tap.pump())
            .map_err(|e| Failed::Fatal(format!("gains {} refused: {e}", show(&params))))?;
        if let Some(l) = self.tap.lease.as_mut() {
            l.started();
        }
        Ok(reply)
    }

    /// Drains the trace until `cut` takes the experiment of the trial `params` out of it,
    /// trying once the newest sample satisfies `ready` (cutting scans the whole trace), and
    /// says what each [`CutError`] means for the run.
    pub(crate) fn take<T>(
        &mut self,
        params: &ParamSet,
        ready: impl Fn(&TraceSample) -> bool,
        cut: impl Fn(&[TraceSample]) -> Result<T, CutError>,
    ) -> Result<T, Failed> {
        let t0 = Instant::now();
        loop {
            let tap = &mut self.tap;
            tap.pump().map_err(Failed::Fatal)?;
            if let Some(lost) = tap.lost.take() {
                return Err(Failed::Disturbed(lost));
            }
            let result = match tap.last.as_ref().is_some_and(&ready) {
                true => cut(&tap.buf),
                false => Err(CutError::Incomplete("the experiment has not ended")),
            };
            match result {
                Ok(m) => {
                    self.tap.collecting = false;
                    return Ok(m);
                }
                Err(CutError::Disturbed(m)) => return Err(Failed::Disturbed(m)),
                Err(CutError::Withdrawn(c)) => return Err(self.withdrawn(params, c)),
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

    /// What a withdrawal of the trial `params` at `cycle` means for the session: a lapsed
    /// lease (the host stalled the tuner past it) is a disturbance; a guard trip ends the
    /// session, as the gains it would try next are as unsafe.
    pub(crate) fn withdrawn(&self, params: &ParamSet, cycle: u64) -> Failed {
        let st = match self.axis.status_now() {
            Ok(s) => s,
            Err(e) => return Failed::Fatal(e),
        };
        let cause = RevertCause::try_from(st.last_revert).unwrap_or(RevertCause::None);
        let what = format!(
            "the daemon withdrew the trial {} at cycle {cycle} ({})",
            show(params),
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

    /// Ends the session's trials: offers the best gains (`cost` their J), then commits them
    /// or goes back to the committed ones. Returns what is in force, in words.
    pub(crate) fn conclude(
        &mut self,
        best: ParamSet,
        cost: f64,
        commit: bool,
    ) -> Result<String, String> {
        let tap = &mut self.tap;
        let offer = GainsRequest {
            cost,
            ..GainsRequest::with_params(GainsOp::Offer, best)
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

impl Drop for Trials {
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
