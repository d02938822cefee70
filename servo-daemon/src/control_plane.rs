//! The control plane, on an ordinary thread: the request/response control and gains
//! services, the status published at about 10 Hz, the log of state changes, and systemd's
//! readiness and watchdog. It validates every request before anything reaches the loop's
//! mailbox.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use control::profile::{JerkLimitedMove, MoveLimits};
use control::scan::ScanProfile;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use ipc_types::{
    ControlReply, ControlRequest, FaultCause, GainsReply, GainsRequest, LawKind, LawMode,
    PROTOCOL_VERSION, Refusal, RequestKind, ServoState, StatusSample, put_str,
};
use tracing::{info, warn};

use crate::config::GainEnvelope;
use crate::gains_service::{GainsService, last_withdrawal};
use crate::notify::Supervisor;
use crate::shared::{Ack, LoopReply, LoopRequest, Shared, load_f64};

/// What the status says about the daemon that never changes.
pub struct Identity {
    /// The law that runs.
    pub law: LawKind,
    /// Its ISMC mode (`None` for the others).
    pub law_mode: LawMode,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// What paces the loop.
    pub clock: ipc_types::ClockKind,
    /// The real-time setup was granted.
    pub realtime_ok: bool,
    /// Position limit, m (moves beyond it are refused).
    pub position_limit_m: f64,
    /// The named profiles.
    pub profiles: BTreeMap<String, MoveLimits>,
    /// The named scans.
    pub scans: BTreeMap<String, ScanProfile>,
    /// Where live gains must stay (for the status's word on the stability bound).
    pub envelope: GainEnvelope,
    /// Where identification excitations must stay.
    pub excitation: crate::excitation::ExcitationSection,
}

/// The request-response ports of the control plane.
pub struct Servers {
    /// Enable, disable, move, reset, shutdown, status.
    pub control: Server<ipc::Service, ControlRequest, (), ControlReply, ()>,
    /// Gains get and set.
    pub gains: Server<ipc::Service, GainsRequest, (), GainsReply, ()>,
}

/// Serves requests and publishes status until `shared.stop` is set.
pub fn run(
    servers: &Servers,
    status: &Publisher<ipc::Service, StatusSample, ()>,
    shared: &Shared,
    id: &Identity,
    gains: &mut GainsService,
    loop_allocations: impl Fn() -> u64,
) {
    let mut seq = 0u64;
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_state = ServoState::Disabled;
    let mut reverts = 0;
    let mut systemd = Supervisor::from_env();
    while !shared.stop.load(Ordering::Relaxed) {
        serve(&servers.control, "control", |req| {
            handle(req, shared, id, &mut seq)
        });
        serve(&servers.gains, "gains", |req| {
            gains.handle(req, shared, &mut seq)
        });
        systemd.tick(shared.tele.cycles.load(Ordering::Relaxed));
        let state = loop_state(shared);
        if state != last_state {
            if state == ServoState::Faulted {
                warn!("state {last_state} -> faulted: {}", fault_text(shared));
            } else {
                info!("state {last_state} -> {state}");
            }
            last_state = state;
        }
        let n = shared.tele.reverts.load(Ordering::Relaxed);
        if n != reverts {
            reverts = n;
            warn!(
                "trial gains or excitation {}; committed gains v{} in force",
                last_withdrawal(shared),
                shared.tele.committed_version.load(Ordering::Relaxed)
            );
        }
        if last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            let _ = status.send_copy(status_sample(shared, id, loop_allocations()));
        } else {
            // A new subscriber (a `tuner-client status`) gets the last status now rather than
            // at the next publication, up to 100 ms on.
            let _ = status.update_connections();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    systemd.stopping();
    let _ = status.send_copy(status_sample(shared, id, loop_allocations()));
}

/// Answers every waiting request of one service.
fn serve<Req, Rep>(
    server: &Server<ipc::Service, Req, (), Rep, ()>,
    what: &str,
    mut answer: impl FnMut(&Req) -> Rep,
) where
    Req: std::fmt::Debug + ZeroCopySend,
    Rep: std::fmt::Debug + ZeroCopySend + Copy,
{
    loop {
        let req = match server.receive() {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(e) => {
                warn!("{what} service: cannot receive a request: {e:?}");
                break;
            }
        };
        let reply = answer(req.payload());
        if let Err(e) = req.send_copy(reply) {
            warn!("{what} service: cannot send the reply: {e:?}");
        }
    }
}

/// The loop's state (the loop stores only values of [`ServoState`]).
fn loop_state(shared: &Shared) -> ServoState {
    ServoState::try_from(shared.tele.state.load(Ordering::Relaxed)).unwrap_or(ServoState::Faulted)
}

/// Hands a validated request to the loop and waits for its reply: what the loop did, the
/// cycle it took effect at and the gains in force after it.
pub(crate) fn submit(
    shared: &Shared,
    seq: &mut u64,
    req: LoopRequest,
) -> Result<LoopReply, &'static str> {
    *seq += 1;
    if shared.mailbox.push((*seq, req)).is_err() {
        return Err("the loop's mailbox is full; try again");
    }
    let t0 = Instant::now();
    loop {
        // Replies to requests given up on are dropped here.
        while let Some(r) = shared.replies.pop() {
            if r.seq == *seq {
                return Ok(r);
            }
        }
        if t0.elapsed() > Duration::from_secs(2) || shared.stop.load(Ordering::Relaxed) {
            return Err("the loop did not take the request within 2 s");
        }
        std::thread::sleep(Duration::from_micros(100));
    }
}

fn fault_text(shared: &Shared) -> String {
    let t = &shared.tele;
    let cause =
        FaultCause::try_from(t.last_fault.load(Ordering::Relaxed)).unwrap_or(FaultCause::None);
    if cause == FaultCause::None {
        return String::new();
    }
    let at = t.fault_cycle.load(Ordering::Relaxed);
    match cause {
        FaultCause::DriveFault => format!(
            "drive fault {:#06x} at cycle {at}",
            t.fault_code.load(Ordering::Relaxed)
        ),
        _ => format!("{} at cycle {at}", cause.name()),
    }
}

fn reply(shared: &Shared, refusal: Refusal, start_cycle: u64, msg: &str) -> ControlReply {
    let mut r = ControlReply {
        cycle: shared.tele.cycle.load(Ordering::Relaxed),
        timestamp_ns: servo_rt::now_ns(),
        protocol: PROTOCOL_VERSION,
        accepted: (refusal == Refusal::None) as u32,
        state: shared.tele.state.load(Ordering::Relaxed),
        refusal: refusal as u32,
        start_cycle,
        message: [0; 120],
    };
    put_str(&mut r.message, msg);
    r
}

fn handle(req: &ControlRequest, shared: &Shared, id: &Identity, seq: &mut u64) -> ControlReply {
    // The protocol version was checked when the client's port opened the service.
    let kind = match RequestKind::try_from(req.kind) {
        Ok(k) => k,
        Err(e) => return reply(shared, Refusal::Invalid, u64::MAX, &e.to_string()),
    };
    let loop_req = match kind {
        RequestKind::Status => return reply(shared, Refusal::None, u64::MAX, "ok"),
        RequestKind::Shutdown => {
            info!("shutdown requested");
            shared.stop.store(true, Ordering::Relaxed);
            return reply(
                shared,
                Refusal::None,
                u64::MAX,
                "shutting down: safe command, then exit",
            );
        }
        RequestKind::Enable => LoopRequest::Enable,
        RequestKind::Disable => LoopRequest::Disable,
        RequestKind::ResetFault => LoopRequest::ResetFault,
        RequestKind::Move => {
            let target = req.target_m;
            if !(target.is_finite() && target.abs() <= id.position_limit_m) {
                return reply(
                    shared,
                    Refusal::Invalid,
                    u64::MAX,
                    &format!(
                        "move target {target} m is outside the position limit ±{} m",
                        id.position_limit_m
                    ),
                );
            }
            let name = ipc_types::get_str(&req.profile);
            let name = if name.is_empty() { "default" } else { name };
            let Some(limits) = id.profiles.get(name).copied() else {
                let known: Vec<&str> = id.profiles.keys().map(|s| s.as_str()).collect();
                return reply(
                    shared,
                    Refusal::Invalid,
                    u64::MAX,
                    &format!("unknown profile {name:?}; known: {}", known.join(", ")),
                );
            };
            if let Err(e) = JerkLimitedMove::new(0.0, target, limits) {
                return reply(
                    shared,
                    Refusal::Invalid,
                    u64::MAX,
                    &format!("move refused: {e}"),
                );
            }
            LoopRequest::Move {
                target_m: target,
                limits,
            }
        }
        RequestKind::Scan => {
            let name = ipc_types::get_str(&req.profile);
            let only = (id.scans.len() == 1)
                .then(|| id.scans.keys().next())
                .flatten();
            let Some(scan) = id.scans.get(name).or_else(|| {
                only.filter(|_| name.is_empty())
                    .and_then(|n| id.scans.get(n))
            }) else {
                let known: Vec<&str> = id.scans.keys().map(|s| s.as_str()).collect();
                return reply(
                    shared,
                    Refusal::Invalid,
                    u64::MAX,
                    &match known.is_empty() {
                        true => "no scans in the daemon's config (add a [scans.NAME] table)".into(),
                        false => format!("unknown scan {name:?}; known: {}", known.join(", ")),
                    },
                );
            };
            LoopRequest::Scan(*scan)
        }
        RequestKind::Identify => match excite_request(req, shared, id) {
            Ok(r) => r,
            Err((refusal, why)) => {
                warn!("identification {why}");
                return reply(shared, refusal, u64::MAX, &why);
            }
        },
    };
    let (ack, cycle) = match submit(shared, seq, loop_req) {
        Ok(r) => (r.ack, r.cycle),
        Err(why) => return reply(shared, Refusal::LoopUnavailable, u64::MAX, why),
    };
    let (refusal, msg) = match (ack, loop_req) {
        (Ack::Done, LoopRequest::Enable) => (Refusal::None, format!("enabled at cycle {cycle}")),
        (Ack::Done, LoopRequest::Disable) => (Refusal::None, format!("disabled at cycle {cycle}")),
        (Ack::Done, LoopRequest::ResetFault) => (
            Refusal::None,
            format!("fault reset at cycle {cycle}: disabled"),
        ),
        (Ack::Done, LoopRequest::Move { target_m, .. }) => (
            Refusal::None,
            format!("move to {target_m} m started at cycle {cycle}"),
        ),
        (Ack::Done, LoopRequest::Scan(scan)) => (
            Refusal::None,
            format!(
                "scan of {} m, {} s, started at cycle {cycle}",
                scan.stroke_m(),
                scan.total_s()
            ),
        ),
        (
            Ack::Done,
            LoopRequest::Excite {
                period_samples,
                periods,
            },
        ) => (
            Refusal::None,
            format!(
                "excitation of {periods} periods of {period_samples} samples started at cycle {cycle}"
            ),
        ),
        (Ack::MoveRefused, LoopRequest::Excite { .. }) => (
            Refusal::Unreachable,
            "refused: the period does not fit the loop's excitation table".into(),
        ),
        (Ack::Busy, LoopRequest::Excite { .. }) => (
            Refusal::Busy,
            "refused: the axis is not at rest (a move, scan or excitation is in progress)".into(),
        ),
        (Ack::MoveRefused, LoopRequest::Scan(_)) => (
            Refusal::Unreachable,
            "refused: the scan from the current setpoint would pass the position limit".into(),
        ),
        (Ack::NoSample, _) => (
            Refusal::NoSample,
            "refused: no good encoder sample (is the plant running?)".into(),
        ),
        (Ack::Faulted, _) => (
            Refusal::Faulted,
            format!("refused: faulted ({}); reset first", fault_text(shared)),
        ),
        (Ack::NotEnabled, _) => (Refusal::NotEnabled, "refused: not enabled".into()),
        (Ack::MoveRefused, _) => (
            Refusal::Unreachable,
            "refused: the profile cannot reach the target from the current setpoint".into(),
        ),
        (Ack::Busy, _) => (
            Refusal::Busy,
            "refused: a move, scan or excitation is in progress".into(),
        ),
        (Ack::NotFaulted, _) => (Refusal::NotFaulted, "refused: not faulted".into()),
        (Ack::NoGains | Ack::NoTrial, _)
        | (
            Ack::Done,
            LoopRequest::Gains { .. }
            | LoopRequest::Renew(_)
            | LoopRequest::Release
            | LoopRequest::GetGains,
        ) => (
            Refusal::Invalid,
            "gains go through the gains service".into(),
        ),
    };
    let ok = refusal == Refusal::None;
    if ok {
        info!("{msg}");
    }
    let start = if matches!(
        loop_req,
        LoopRequest::Move { .. } | LoopRequest::Scan(_) | LoopRequest::Excite { .. }
    ) && ok
    {
        cycle
    } else {
        u64::MAX
    };
    reply(shared, refusal, start, &msg)
}

/// An identification request checked against the envelope, its period written into the
/// loop's table (off the loop's thread: building the multisine allocates).
fn excite_request(
    req: &ControlRequest,
    shared: &Shared,
    id: &Identity,
) -> Result<LoopRequest, (Refusal, String)> {
    if loop_state(shared) != ServoState::Enabled {
        return Err((Refusal::NotEnabled, "refused: not enabled".into()));
    }
    let ms = id
        .excitation
        .build(&req.excitation, 1.0 / id.rate_hz)
        .map_err(|e| (Refusal::Invalid, e))?;
    shared.excitation.write(ms.table())?;
    info!(
        "identification: {} lines {}-{} Hz, peak {} N, crest factor {:.2}, {} periods of {} samples",
        ms.lines().len(),
        req.excitation.f_lo_hz,
        req.excitation.f_hi_hz,
        req.excitation.peak_n,
        ms.crest_factor(),
        req.excitation.periods,
        req.excitation.period_samples
    );
    Ok(LoopRequest::Excite {
        period_samples: u64::from(req.excitation.period_samples),
        periods: u64::from(req.excitation.periods),
    })
}

fn status_sample(shared: &Shared, id: &Identity, allocs: u64) -> StatusSample {
    let t = &shared.tele;
    let state = t.state.load(Ordering::Relaxed);
    let mut s = StatusSample {
        cycle: t.cycle.load(Ordering::Relaxed),
        timestamp_ns: servo_rt::now_ns(),
        protocol: PROTOCOL_VERSION,
        state,
        last_fault: t.last_fault.load(Ordering::Relaxed),
        fault_active: (loop_state(shared) == ServoState::Faulted) as u32,
        fault_cycle: t.fault_cycle.load(Ordering::Relaxed),
        rate_hz: id.rate_hz,
        gains_version: t.gains_version.load(Ordering::Relaxed),
        committed_version: t.committed_version.load(Ordering::Relaxed),
        reverts: t.reverts.load(Ordering::Relaxed),
        revert_cycle: t.revert_cycle.load(Ordering::Relaxed),
        cycles: t.cycles.load(Ordering::Relaxed),
        overruns: t.overruns.load(Ordering::Relaxed),
        missed_samples: t.missed.load(Ordering::Relaxed),
        late_samples: t.late.load(Ordering::Relaxed),
        out_of_sequence: t.out_of_sequence.load(Ordering::Relaxed),
        non_finite: t.non_finite.load(Ordering::Relaxed),
        stale_setpoints: t.stale_setpoints.load(Ordering::Relaxed),
        trace_dropped: t.trace_dropped.load(Ordering::Relaxed),
        loop_allocations: allocs,
        latency: t.latency.stats(),
        compute: t.compute.stats(),
        command_delay: t.command_delay.stats(),
        late_commands: t.late_commands.load(Ordering::Relaxed),
        position_m: load_f64(&t.position_m),
        error_m: load_f64(&t.error_m),
        command_n: load_f64(&t.command_n),
        realtime_ok: id.realtime_ok as u32,
        clock: id.clock as u32,
        gains_past_limit: gains_past_limit(shared, &id.envelope) as u32,
        gains_trial: t.gains_trial.load(Ordering::Relaxed) as u32,
        law: id.law as u32,
        law_mode: id.law_mode as u32,
        last_revert: t.last_revert.load(Ordering::Relaxed),
        reserved: 0,
        fault_detail: [0; 96],
    };
    put_str(&mut s.fault_detail, &fault_text(shared));
    s
}

/// Whether the gains in force are past the κ/ε stability bound (taken with an override).
fn gains_past_limit(shared: &Shared, envelope: &GainEnvelope) -> bool {
    let (kappa, eps) = (load_f64(&shared.tele.kappa), load_f64(&shared.tele.eps));
    control::ismc::IsmcGains::new(kappa, eps).is_ok_and(|g| envelope.past_bound(&g))
}
