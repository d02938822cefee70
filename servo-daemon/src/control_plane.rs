//! The control plane, on an ordinary thread: the request/response control and gains
//! services, the status published at about 10 Hz, the log of state changes, and systemd's
//! readiness and watchdog. It validates every request before anything reaches the loop's
//! mailbox.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use control::ismc::IsmcGains;
use control::profile::{JerkLimitedMove, MoveLimits};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use ipc_types::{
    ControlReply, ControlRequest, FaultCause, GainsOp, GainsReply, GainsRequest, PROTOCOL_VERSION,
    RequestKind, ServoState, StatusSample, put_str,
};
use tracing::{info, warn};

use crate::config::GainEnvelope;
use crate::notify::Supervisor;
use crate::shared::{Ack, LoopRequest, Shared, load_f64};

/// What the status says about the daemon that never changes.
pub struct Identity {
    /// Law name.
    pub law: String,
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// 0 realtime, 1 lockstep.
    pub clock: u32,
    /// The real-time setup was granted.
    pub realtime_ok: bool,
    /// Position limit, m (moves beyond it are refused).
    pub position_limit_m: f64,
    /// The named profiles.
    pub profiles: BTreeMap<String, MoveLimits>,
    /// Where live gains must stay.
    pub envelope: GainEnvelope,
}

/// The request-response ports of the control plane.
pub struct Servers {
    /// Enable, disable, move, reset, shutdown, status.
    pub control: Server<ipc::Service, ControlRequest, (), ControlReply, ()>,
    /// Gains get and set.
    pub gains: Server<ipc::Service, GainsRequest, (), GainsReply, ()>,
}

/// The ISMC gains the control plane has put in force (it is their only writer).
struct GainsInForce {
    gains: Option<IsmcGains>,
    effective_cycle: u64,
}

/// Serves requests and publishes status until `shared.stop` is set.
pub fn run(
    servers: &Servers,
    status: &Publisher<ipc::Service, StatusSample, ()>,
    shared: &Shared,
    id: &Identity,
    initial_gains: Option<IsmcGains>,
    loop_allocations: impl Fn() -> u64,
) {
    let mut seq = 0u64;
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let mut last_state = ServoState::Disabled;
    let mut in_force = GainsInForce {
        gains: initial_gains,
        effective_cycle: 0,
    };
    let mut systemd = Supervisor::from_env();
    while !shared.stop.load(Ordering::Relaxed) {
        loop {
            let req = match servers.control.receive() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => {
                    warn!("control service: {e:?}");
                    break;
                }
            };
            let reply = handle(req.payload(), shared, id, &mut seq);
            if let Err(e) = req.send_copy(reply) {
                warn!("control reply: {e:?}");
            }
        }
        loop {
            let req = match servers.gains.receive() {
                Ok(Some(r)) => r,
                Ok(None) => break,
                Err(e) => {
                    warn!("gains service: {e:?}");
                    break;
                }
            };
            let reply = handle_gains(req.payload(), shared, id, &mut in_force, &mut seq);
            if let Err(e) = req.send_copy(reply) {
                warn!("gains reply: {e:?}");
            }
        }
        systemd.tick(shared.tele.cycles.load(Ordering::Relaxed));
        let state = ServoState::from_u32(shared.tele.state.load(Ordering::Relaxed));
        if state != last_state {
            if state == ServoState::Faulted {
                warn!(
                    "state {} -> faulted: {}",
                    last_state.name(),
                    fault_text(shared)
                );
            } else {
                info!("state {} -> {}", last_state.name(), state.name());
            }
            last_state = state;
        }
        if last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            let _ = status.send_copy(status_sample(shared, id, loop_allocations()));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    systemd.stopping();
    let _ = status.send_copy(status_sample(shared, id, loop_allocations()));
}

/// Hands a validated request to the loop and waits for its acknowledgement: what the loop
/// did and the cycle it took effect at.
fn submit(shared: &Shared, seq: &mut u64, req: LoopRequest) -> Result<(Ack, u64), &'static str> {
    *seq += 1;
    if shared.mailbox.push((*seq, req)).is_err() {
        return Err("the loop's mailbox is full; try again");
    }
    let t0 = Instant::now();
    while shared.ack_seq.load(Ordering::Acquire) != *seq {
        if t0.elapsed() > Duration::from_secs(2) || shared.stop.load(Ordering::Relaxed) {
            return Err("the loop did not take the request within 2 s");
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    Ok((
        Ack::from_u32(shared.ack.load(Ordering::Relaxed)),
        shared.ack_cycle.load(Ordering::Relaxed),
    ))
}

/// Checks live gains: finite, κ ≥ 0, ε > 0 (the law's own rule) and inside the envelope.
fn validate_gains(kappa: f64, eps: f64, env: &GainEnvelope) -> Result<IsmcGains, String> {
    let g = IsmcGains::new(kappa, eps).map_err(|e| e.to_string())?;
    if !(env.kappa_min..=env.kappa_max).contains(&kappa) {
        return Err(format!(
            "kappa {kappa} is outside the envelope [{}, {}]",
            env.kappa_min, env.kappa_max
        ));
    }
    if !(env.eps_min..=env.eps_max).contains(&eps) {
        return Err(format!(
            "eps {eps} is outside the envelope [{}, {}]",
            env.eps_min, env.eps_max
        ));
    }
    Ok(g)
}

fn handle_gains(
    req: &GainsRequest,
    shared: &Shared,
    id: &Identity,
    in_force: &mut GainsInForce,
    seq: &mut u64,
) -> GainsReply {
    let answer = |accepted: bool, in_force: &GainsInForce, msg: &str| {
        let g = in_force.gains.unwrap_or(IsmcGains {
            kappa: f64::NAN,
            eps: f64::NAN,
        });
        let mut r = GainsReply {
            cycle: shared.tele.cycle.load(Ordering::Relaxed),
            timestamp_ns: ipc_types::monotonic_ns(),
            protocol: PROTOCOL_VERSION,
            accepted: accepted as u32,
            version: shared.tele.gains_version.load(Ordering::Relaxed),
            effective_cycle: in_force.effective_cycle,
            kappa: g.kappa,
            eps: g.eps,
            message: [0; 120],
        };
        put_str(&mut r.message, msg);
        r
    };
    if req.protocol != PROTOCOL_VERSION {
        let msg = format!(
            "protocol version mismatch: request {}, daemon {PROTOCOL_VERSION}",
            req.protocol
        );
        return answer(false, in_force, &msg);
    }
    if in_force.gains.is_none() {
        return answer(
            false,
            in_force,
            &format!("law {} has no kappa/eps gains", id.law),
        );
    }
    if req.op == GainsOp::Get as u32 {
        return answer(true, in_force, "ok");
    }
    if req.op != GainsOp::Set as u32 {
        return answer(
            false,
            in_force,
            &format!("unknown gains operation {}", req.op),
        );
    }
    let g = match validate_gains(req.kappa, req.eps, &id.envelope) {
        Ok(g) => g,
        Err(why) => {
            warn!("gains refused: {why}");
            return answer(
                false,
                in_force,
                &format!("refused: {why}; the running gains stay"),
            );
        }
    };
    match submit(shared, seq, LoopRequest::SetGains(g)) {
        Ok((Ack::Done, cycle)) => {
            *in_force = GainsInForce {
                gains: Some(g),
                effective_cycle: cycle,
            };
            let version = shared.tele.gains_version.load(Ordering::Relaxed);
            info!(
                "gains v{version}: kappa {} N, eps {} m/s from cycle {cycle}",
                g.kappa, g.eps
            );
            answer(
                true,
                in_force,
                &format!(
                    "kappa {} eps {} in force from cycle {cycle}",
                    g.kappa, g.eps
                ),
            )
        }
        Ok((_, _)) => answer(
            false,
            in_force,
            &format!("law {} has no kappa/eps gains", id.law),
        ),
        Err(why) => answer(false, in_force, why),
    }
}

fn fault_text(shared: &Shared) -> String {
    let t = &shared.tele;
    let cause = FaultCause::from_u32(t.last_fault.load(Ordering::Relaxed));
    if cause == FaultCause::None {
        return String::new();
    }
    format!(
        "{} at cycle {}",
        cause.name(),
        t.fault_cycle.load(Ordering::Relaxed)
    )
}

fn reply(shared: &Shared, accepted: bool, start_cycle: u64, msg: &str) -> ControlReply {
    let mut r = ControlReply {
        cycle: shared.tele.cycle.load(Ordering::Relaxed),
        timestamp_ns: ipc_types::monotonic_ns(),
        protocol: PROTOCOL_VERSION,
        accepted: accepted as u32,
        state: shared.tele.state.load(Ordering::Relaxed),
        reserved: 0,
        start_cycle,
        message: [0; 120],
    };
    put_str(&mut r.message, msg);
    r
}

fn handle(req: &ControlRequest, shared: &Shared, id: &Identity, seq: &mut u64) -> ControlReply {
    if req.protocol != PROTOCOL_VERSION {
        return reply(
            shared,
            false,
            u64::MAX,
            &format!(
                "protocol version mismatch: request {}, daemon {PROTOCOL_VERSION}",
                req.protocol
            ),
        );
    }
    let Some(kind) = RequestKind::from_u32(req.kind) else {
        return reply(
            shared,
            false,
            u64::MAX,
            &format!("unknown request kind {}", req.kind),
        );
    };
    let loop_req = match kind {
        RequestKind::Status => return reply(shared, true, u64::MAX, "ok"),
        RequestKind::Shutdown => {
            info!("shutdown requested");
            shared.stop.store(true, Ordering::Relaxed);
            return reply(
                shared,
                true,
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
                    false,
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
                    false,
                    u64::MAX,
                    &format!("unknown profile {name:?}; known: {}", known.join(", ")),
                );
            };
            if let Err(e) = JerkLimitedMove::new(0.0, target, limits) {
                return reply(shared, false, u64::MAX, &format!("move refused: {e}"));
            }
            LoopRequest::Move {
                target_m: target,
                limits,
            }
        }
    };
    let (ack, cycle) = match submit(shared, seq, loop_req) {
        Ok(a) => a,
        Err(why) => return reply(shared, false, u64::MAX, why),
    };
    let (ok, msg) = match (ack, loop_req) {
        (Ack::Done, LoopRequest::Enable) => (true, format!("enabled at cycle {cycle}")),
        (Ack::Done, LoopRequest::Disable) => (true, format!("disabled at cycle {cycle}")),
        (Ack::Done, LoopRequest::ResetFault) => {
            (true, format!("fault reset at cycle {cycle}: disabled"))
        }
        (Ack::Done, LoopRequest::Move { target_m, .. }) => (
            true,
            format!("move to {target_m} m started at cycle {cycle}"),
        ),
        (Ack::NoSample, _) => (
            false,
            "refused: no good encoder sample (is the plant running?)".into(),
        ),
        (Ack::Faulted, _) => (
            false,
            format!("refused: faulted ({}); reset first", fault_text(shared)),
        ),
        (Ack::NotEnabled, _) => (false, "refused: not enabled".into()),
        (Ack::Busy, _) => (false, "refused: a move is in progress".into()),
        (Ack::NotFaulted, _) => (false, "refused: not faulted".into()),
        (Ack::NoGains, _) | (Ack::Done, LoopRequest::SetGains(_)) => {
            (false, "gains go through the gains service".into())
        }
    };
    if ok {
        info!("{msg}");
    }
    let start = if matches!(loop_req, LoopRequest::Move { .. }) && ok {
        cycle
    } else {
        u64::MAX
    };
    reply(shared, ok, start, &msg)
}

fn status_sample(shared: &Shared, id: &Identity, allocs: u64) -> StatusSample {
    let t = &shared.tele;
    let state = t.state.load(Ordering::Relaxed);
    let mut s = StatusSample {
        cycle: t.cycle.load(Ordering::Relaxed),
        timestamp_ns: ipc_types::monotonic_ns(),
        protocol: PROTOCOL_VERSION,
        state,
        last_fault: t.last_fault.load(Ordering::Relaxed),
        fault_active: (ServoState::from_u32(state) == ServoState::Faulted) as u32,
        fault_cycle: t.fault_cycle.load(Ordering::Relaxed),
        rate_hz: id.rate_hz,
        gains_version: t.gains_version.load(Ordering::Relaxed),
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
        position_m: load_f64(&t.position_m),
        error_m: load_f64(&t.error_m),
        command_n: load_f64(&t.command_n),
        realtime_ok: id.realtime_ok as u32,
        clock: id.clock,
        law: [0; 32],
        fault_detail: [0; 96],
    };
    put_str(&mut s.law, &id.law);
    put_str(&mut s.fault_detail, &fault_text(shared));
    s
}
