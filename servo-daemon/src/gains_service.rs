//! The gains service, on the control plane: the named parameters of the law (any law's:
//! `control::law_params`). Committed gains (set, commit of an offer,
//! rollback; persisted in the [`GainsStore`] before the loop takes them), trial gains under
//! a lease (try, renew, release), the history, and the one line per change for the log.
//! It owns the version numbers; the loop owns the gains in force.

// Refusals carry the gains in force by value (see `Answer`).
#![allow(clippy::result_large_err)]

use std::sync::atomic::Ordering;

use control::any_law::AnyLaw;
use control::law_params::{CheckedParams, LawParams};
use ipc_types::{
    GainsOp, GainsRecord, GainsReply, GainsRequest, LawKind, PROTOCOL_VERSION, ParamSet,
    gains_flags, get_str, put_str,
};
use tracing::{info, warn};

use crate::config::{GainEnvelope, GainsRefused, StabilityBound};
use crate::control_plane::submit;
use crate::gains_store::{GainsEntry, GainsStore, unix_time_ns};
use crate::shared::{Ack, GainsInForce, LoopReply, LoopRequest, Shared};

/// Gains a tuning session offered, for a later commit.
#[derive(Debug, Clone, PartialEq)]
struct Offer {
    gains: CheckedParams,
    cost_m2: Option<f64>,
    tool: String,
    past_limit: bool,
}

/// The gains service's state.
pub struct GainsService {
    envelope: GainEnvelope,
    /// The longest lease, ms.
    lease_max_ms: u32,
    store: GainsStore,
    /// The config's law, at rest: its parameters are version 0 (what `rollback --to 0` goes
    /// back to), its rules check every change.
    configured: AnyLaw,
    /// Which law, on every parameter set the service sends.
    law_kind: LawKind,
    offer: Option<Offer>,
    /// The next version to give out (trials take one too).
    next_version: u64,
}

/// A refusal or an answer, before it becomes a reply. The refusal carries the gains in force
/// by value (a law's parameters, ~100 bytes): one per request, off the loop, so not boxed.
type Answer = Result<(Option<GainsInForce>, String), (Option<GainsInForce>, String)>;

impl GainsService {
    /// Over `store`, for the law `configured` of kind `law_kind`, as the config built it.
    pub fn new(
        envelope: GainEnvelope,
        lease_max_ms: u32,
        store: GainsStore,
        configured: AnyLaw,
        law_kind: LawKind,
    ) -> Self {
        let next_version = store.next_version();
        Self {
            envelope,
            lease_max_ms,
            store,
            configured,
            law_kind,
            offer: None,
            next_version,
        }
    }

    /// Answers one request.
    pub fn handle(&mut self, req: &GainsRequest, shared: &Shared, seq: &mut u64) -> GainsReply {
        let op = GainsOp::try_from(req.op);
        let answer = match op {
            Err(e) => Err((None, e.to_string())),
            Ok(op) => self.answer(op, req, shared, seq),
        };
        let (accepted, (g, msg)) = match answer {
            Ok(a) => (true, a),
            Err(r) => (false, r),
        };
        // A refusal still says what is in force.
        let g = g.or_else(|| {
            submit(shared, seq, LoopRequest::GetGains)
                .ok()
                .map(|r| r.gains)
        });
        let mut reply = reply(shared, self.law_kind, accepted, g, &msg);
        if op == Ok(GainsOp::History) {
            reply.entries = self.store.history().len() as u32;
            if let Some(e) = usize::try_from(req.version)
                .ok()
                .and_then(|i| self.store.history().get(i))
            {
                reply.entry = record(e, self.law_kind);
            }
        }
        reply
    }

    fn answer(
        &mut self,
        op: GainsOp,
        req: &GainsRequest,
        shared: &Shared,
        seq: &mut u64,
    ) -> Answer {
        let tool = match get_str(&req.tool) {
            "" => "unnamed client",
            t => t,
        }
        .to_string();
        match op {
            GainsOp::Get | GainsOp::History => Ok((None, "ok".into())),
            GainsOp::Set => {
                let (gains, past_limit) = self.checked(req, shared, seq)?;
                self.commit(shared, seq, gains, None, tool, past_limit)
            }
            GainsOp::Commit => {
                let o = self
                    .offer
                    .take()
                    .ok_or((None, "nothing to commit: no tuning session has offered gains since the daemon started".to_string()))?;
                self.commit(shared, seq, o.gains, o.cost_m2, o.tool, o.past_limit)
            }
            GainsOp::Rollback => self.rollback(req.version, shared, seq, tool),
            GainsOp::Offer => {
                let (gains, past_limit) = self.checked(req, shared, seq)?;
                let cost_m2 = req.cost.is_finite().then_some(req.cost);
                let msg = format!(
                    "offered {} (J {:?}); `gains commit` commits them",
                    show(gains.params()),
                    cost_m2
                );
                self.offer = Some(Offer {
                    gains,
                    cost_m2,
                    tool,
                    past_limit,
                });
                Ok((None, msg))
            }
            GainsOp::Try => {
                let (gains, _) = self.checked(req, shared, seq)?;
                let until = self.lease_end(req.lease_ms)?;
                let version = self.take_version();
                let r = apply(
                    shared,
                    seq,
                    LoopRequest::Gains {
                        gains,
                        version,
                        trial_until_ns: Some(until),
                    },
                )?;
                let msg = format!(
                    "trial v{version}: {} from cycle {} for {} ms unless renewed (committed v{})",
                    show(gains.params()),
                    r.cycle,
                    req.lease_ms,
                    r.gains.committed_version
                );
                info!("gains {msg} ({tool})");
                Ok((Some(r.gains), msg))
            }
            GainsOp::Renew => {
                let until = self.lease_end(req.lease_ms)?;
                let r = apply(shared, seq, LoopRequest::Renew(until))?;
                Ok((
                    Some(r.gains),
                    format!("trial v{} renewed for {} ms", r.gains.version, req.lease_ms),
                ))
            }
            GainsOp::Release => {
                let r = apply(shared, seq, LoopRequest::Release)?;
                Ok((
                    Some(r.gains),
                    format!(
                        "trial ended: committed v{} in force from cycle {}",
                        r.gains.version, r.cycle
                    ),
                ))
            }
        }
    }

    /// The request's parameters over those in force, checked against the envelope, and
    /// whether they are past the bound.
    fn checked(
        &self,
        req: &GainsRequest,
        shared: &Shared,
        seq: &mut u64,
    ) -> Result<(CheckedParams, bool), (Option<GainsInForce>, String)> {
        let refused = |why: String| {
            let why = GainsRefused {
                key: "",
                why,
                past_bound: false,
            };
            warn!("gains refused: {why}");
            (None, why.reply())
        };
        if req.params.law != 0 && req.params.law != self.law_kind as u32 {
            return Err(refused(format!(
                "these are {}'s parameters; this daemon runs {}",
                LawKind::name_of(req.params.law),
                self.law_kind
            )));
        }
        if req.params.count == 0 {
            return Err(refused("no parameters given".into()));
        }
        let in_force = submit(shared, seq, LoopRequest::GetGains)
            .map_err(|why| (None, why.to_string()))?
            .gains
            .params;
        let params = req
            .params
            .iter()
            .try_fold(in_force, |p, (name, v)| p.with(name, v))
            .map_err(|e| refused(e.to_string()))?;
        let bound = StabilityBound::overridden(req.flags & gains_flags::PAST_STABILITY_LIMIT != 0);
        match self.envelope.check_params(&self.configured, params, bound) {
            Ok(g) => Ok((g, self.past_bound(g.params()))),
            Err(why) => {
                warn!("gains refused: {why}");
                Err((None, why.reply()))
            }
        }
    }

    fn past_bound(&self, params: &LawParams) -> bool {
        params.ismc().is_some_and(|g| self.envelope.past_bound(&g))
    }

    fn lease_end(&self, lease_ms: u32) -> Result<u64, (Option<GainsInForce>, String)> {
        if lease_ms == 0 || lease_ms > self.lease_max_ms {
            return Err((
                None,
                format!(
                    "a lease must be 1..={} ms (tuning.lease_max_ms), got {lease_ms}",
                    self.lease_max_ms
                ),
            ));
        }
        Ok(servo_rt::now_ns() + u64::from(lease_ms) * 1_000_000)
    }

    fn take_version(&mut self) -> u64 {
        let v = self.next_version;
        self.next_version += 1;
        v
    }

    /// Persists, then hands to the loop: the committed gains are always the file's.
    fn commit(
        &mut self,
        shared: &Shared,
        seq: &mut u64,
        gains: CheckedParams,
        cost_m2: Option<f64>,
        tool: String,
        past_limit: bool,
    ) -> Answer {
        let version = self.take_version();
        let entry = GainsEntry {
            version,
            params: GainsEntry::named(gains.params()),
            cost_m2,
            unix_time_ns: unix_time_ns(),
            tool: tool.clone(),
            past_limit,
        };
        self.store.commit(entry).map_err(|e| {
            warn!("gains commit refused: {e}");
            (None, format!("refused: {e}; the committed gains stay"))
        })?;
        let r = apply(
            shared,
            seq,
            LoopRequest::Gains {
                gains,
                version,
                trial_until_ns: None,
            },
        )?;
        let past = match past_limit {
            true => ", PAST the κ/ε stability bound (overridden)",
            false => "",
        };
        let msg = format!(
            "committed v{version}: {} from cycle {}{past}",
            show(gains.params()),
            r.cycle
        );
        info!("gains {msg} ({tool})");
        Ok((Some(r.gains), msg))
    }

    /// Commits again the gains of `to` (0: the config's; `u64::MAX`: the commit before the
    /// last).
    fn rollback(&mut self, to: u64, shared: &Shared, seq: &mut u64, tool: String) -> Answer {
        let h = self.store.history();
        let target = match to {
            u64::MAX => h.len().checked_sub(2).map(|i| h[i].clone()).ok_or((
                None,
                "nothing to roll back to: fewer than two commits (`--to 0` is the config's gains)"
                    .to_string(),
            ))?,
            0 => GainsEntry {
                version: 0,
                params: GainsEntry::named(&self.configured.params()),
                cost_m2: None,
                unix_time_ns: 0,
                tool: "config".into(),
                past_limit: false,
            },
            v => h.iter().find(|e| e.version == v).cloned().ok_or((
                None,
                format!("no commit v{v} in the history (`gains history` lists them)"),
            ))?,
        };
        let gains = target
            .params_of(&self.configured)
            .map_err(|e| e.to_string())
            .and_then(|p| {
                let bound = StabilityBound::overridden(target.past_limit);
                (self.envelope.check_params(&self.configured, p, bound)).map_err(|e| e.to_string())
            })
            .map_err(|why| (None, format!("refused: v{}: {why}", target.version)))?;
        self.commit(
            shared,
            seq,
            gains,
            target.cost_m2,
            format!("{tool} to v{}", target.version),
            target.past_limit,
        )
    }
}

/// Hands a gains request to the loop; its refusal as an answer.
fn apply(
    shared: &Shared,
    seq: &mut u64,
    req: LoopRequest,
) -> Result<LoopReply, (Option<GainsInForce>, String)> {
    let r = submit(shared, seq, req).map_err(|why| (None, why.to_string()))?;
    match r.ack {
        Ack::Done => Ok(r),
        Ack::NoTrial => Err((
            Some(r.gains),
            format!("no trial in force (the last: {})", last_withdrawal(shared)),
        )),
        _ => Err((Some(r.gains), "these are another law's gains".into())),
    }
}

/// The last withdrawal of a trial or an excitation, in words.
pub fn last_withdrawal(shared: &Shared) -> String {
    let t = &shared.tele;
    let cause = ipc_types::RevertCause::try_from(t.last_revert.load(Ordering::Relaxed))
        .unwrap_or(ipc_types::RevertCause::None);
    if cause == ipc_types::RevertCause::None {
        return "none started".into();
    }
    let value = crate::shared::load_f64(&t.revert_value);
    let detail = match cause {
        ipc_types::RevertCause::GuardError => format!(" (|e| {value:.3e} m)"),
        ipc_types::RevertCause::GuardChatter => format!(" (chatter {value:.1} N)"),
        _ => String::new(),
    };
    format!(
        "withdrawn at cycle {}: {}{detail}",
        t.revert_cycle.load(Ordering::Relaxed),
        cause.name()
    )
}

fn reply(
    shared: &Shared,
    law: LawKind,
    accepted: bool,
    g: Option<GainsInForce>,
    msg: &str,
) -> GainsReply {
    let mut r = GainsReply {
        cycle: shared.tele.cycle.load(Ordering::Relaxed),
        timestamp_ns: servo_rt::now_ns(),
        protocol: PROTOCOL_VERSION,
        accepted: accepted as u32,
        version: g.map_or(0, |g| g.version),
        effective_cycle: g.map_or(0, |g| g.effective_cycle),
        params: g.map_or(ParamSet::EMPTY, |g| wire(&g.params, law)),
        committed_version: g.map_or(0, |g| g.committed_version),
        trial: g.is_some_and(|g| g.trial_until_ns.is_some()) as u32,
        entries: 0,
        entry: GainsRecord {
            version: 0,
            params: ParamSet::EMPTY,
            cost: f64::NAN,
            unix_time_ns: 0,
            past_limit: 0,
            reserved: 0,
            tool: [0; 48],
        },
        message: [0; 120],
    };
    put_str(&mut r.message, msg);
    r
}

fn record(e: &GainsEntry, law: LawKind) -> GainsRecord {
    let params = ParamSet::of(law as u32, e.params.iter().map(|(n, &v)| (n.as_str(), v)));
    let mut r = GainsRecord {
        version: e.version,
        // The store's names are the law's (checked at open and at each commit).
        params: params.unwrap_or(ParamSet::EMPTY),
        cost: e.cost_m2.unwrap_or(f64::NAN),
        unix_time_ns: e.unix_time_ns,
        past_limit: e.past_limit as u32,
        reserved: 0,
        tool: [0; 48],
    };
    put_str(&mut r.tool, &e.tool);
    r
}

/// A law's parameters on the wire.
fn wire(params: &LawParams, law: LawKind) -> ParamSet {
    let set = ParamSet::of(law as u32, params.iter().map(|(p, v)| (p.name, v)));
    // A law's names and count fit by construction (`control::law_params::MAX_PARAMS`).
    set.unwrap_or(ParamSet::EMPTY)
}

/// `kappa 40 eps 0.02`: the parameters for the log and the replies.
pub fn show(params: &LawParams) -> String {
    let pairs: Vec<String> = params
        .iter()
        .map(|(p, v)| format!("{} {v}", p.name))
        .collect();
    pairs.join(" ")
}
