//! tuner-client: the operator's tool for a servo axis: status, the control-plane commands
//! and the live gains.

use std::process::ExitCode;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};
use ipc_types::{
    ControlRequest, DurationStats, FaultCause, GainsReply, GainsRequest, PROTOCOL_VERSION,
    RequestKind, ServoState, StatusSample, get_str, put_str, services,
};

/// Shows the status of a servo axis and sends it control-plane commands.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The axis.
    #[arg(long, global = true, default_value = "wafer-x")]
    axis: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the daemon's status.
    Status {
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Disabled -> Enabled.
    Enable,
    /// Enabled -> Disabled (safe command).
    Disable,
    /// Faulted -> Disabled.
    Reset,
    /// Move to a position with a named profile of the daemon's config.
    Move {
        /// Target, m.
        #[arg(long, allow_negative_numbers = true)]
        to: f64,
        /// Profile name (the daemon's `default` if absent).
        #[arg(long)]
        profile: Option<String>,
    },
    /// Ask the daemon to output its safe command and exit.
    Shutdown,
    /// Read or set the ISMC gains κ, ε of the running loop.
    Gains {
        #[command(subcommand)]
        op: GainsCommand,
    },
}

#[derive(Debug, Subcommand)]
enum GainsCommand {
    /// Print the gains in force, their version and the cycle they took effect.
    Get {
        /// As one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Set κ and ε; the daemon checks them against its envelope and applies them at a cycle
    /// boundary without resetting the law.
    Set {
        /// κ, N.
        #[arg(long, allow_negative_numbers = true)]
        kappa: f64,
        /// ε, m/s.
        #[arg(long, allow_negative_numbers = true)]
        eps: f64,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("tuner-client: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    ipc_types::validate_axis(&cli.axis).map_err(|e| format!("--axis: {e}"))?;
    let node = services::node(&format!("tuner-client.{}", cli.axis)).map_err(|e| e.to_string())?;
    let (kind, target, profile) = match &cli.command {
        Command::Status { json } => return status(&node, &cli.axis, *json),
        Command::Enable => (RequestKind::Enable, 0.0, None),
        Command::Disable => (RequestKind::Disable, 0.0, None),
        Command::Reset => (RequestKind::ResetFault, 0.0, None),
        Command::Shutdown => (RequestKind::Shutdown, 0.0, None),
        Command::Move { to, profile } => (RequestKind::Move, *to, profile.as_deref()),
        Command::Gains { op } => return gains(&node, &cli.axis, op),
    };
    let mut req = ControlRequest::new(kind);
    req.timestamp_ns = ipc_types::monotonic_ns();
    req.target_m = target;
    if let Some(p) = profile {
        if p.len() > 31 {
            return Err(format!("--profile: name too long: {p:?}"));
        }
        put_str(&mut req.profile, p);
    }
    let r = request(&node, &cli.axis, req)?;
    let msg = get_str(&r.message);
    if r.accepted == 1 {
        println!("{msg}");
        Ok(())
    } else {
        Err(msg.to_string())
    }
}

type Node = iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>;

fn request(
    node: &Node,
    axis: &str,
    req: ControlRequest,
) -> Result<ipc_types::ControlReply, String> {
    let client =
        services::control_client(node, axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
    call(&client, req, axis)
}

fn gains(node: &Node, axis: &str, op: &GainsCommand) -> Result<(), String> {
    let client = services::gains_client(node, axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
    let req = match op {
        GainsCommand::Get { .. } => GainsRequest::get(),
        GainsCommand::Set { kappa, eps } => GainsRequest::set(*kappa, *eps),
    };
    let r: GainsReply = call(&client, req, axis)?;
    if r.accepted != 1 {
        return Err(get_str(&r.message).to_string());
    }
    match op {
        GainsCommand::Get { json: true } => println!(
            "{}",
            serde_json::json!({"axis": axis, "kappa": r.kappa, "eps": r.eps, "version": r.version, "effective_cycle": r.effective_cycle})
        ),
        GainsCommand::Get { json: false } => println!(
            "axis {axis}: kappa {} N  eps {} m/s  version {}  since cycle {}",
            r.kappa, r.eps, r.version, r.effective_cycle
        ),
        GainsCommand::Set { .. } => println!("gains v{}: {}", r.version, get_str(&r.message)),
    }
    Ok(())
}

/// Sends one request and waits up to 5 s for the reply.
fn call<Req, Rep>(
    client: &iceoryx2::port::client::Client<iceoryx2::prelude::ipc::Service, Req, (), Rep, ()>,
    req: Req,
    axis: &str,
) -> Result<Rep, String>
where
    Req: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend,
    Rep: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend,
{
    let pending = client
        .send_copy(req)
        .map_err(|e| format!("cannot send the request: {e:?}"))?;
    let t0 = Instant::now();
    loop {
        match pending.receive() {
            Ok(Some(r)) => return Ok(*r.payload()),
            Ok(None) => {}
            Err(e) => return Err(format!("no reply: {e:?}")),
        }
        if t0.elapsed() > Duration::from_secs(5) {
            return Err(format!(
                "no reply from the servo-daemon of axis {axis} within 5 s"
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn status(node: &Node, axis: &str, json: bool) -> Result<(), String> {
    // Refuse early and clearly when no daemon serves the axis.
    services::control_client(node, axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
    let sub =
        services::status_subscriber(node, axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
    let t0 = Instant::now();
    let s = loop {
        if let Ok(Some(s)) = sub.receive() {
            break *s.payload();
        }
        if t0.elapsed() > Duration::from_secs(3) {
            return Err(format!(
                "no status from the servo-daemon of axis {axis} within 3 s"
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    if json {
        println!("{}", to_json(axis, &s));
    } else {
        print_status(axis, &s);
    }
    Ok(())
}

fn stats_json(d: &DurationStats) -> serde_json::Value {
    serde_json::json!({
        "count": d.count, "min_us": d.min_ns as f64 / 1e3, "mean_us": d.mean_ns as f64 / 1e3,
        "p50_us": d.p50_ns as f64 / 1e3, "p99_us": d.p99_ns as f64 / 1e3,
        "p999_us": d.p999_ns as f64 / 1e3, "max_us": d.max_ns as f64 / 1e3,
    })
}

fn to_json(axis: &str, s: &StatusSample) -> serde_json::Value {
    serde_json::json!({
        "axis": axis,
        "protocol": s.protocol,
        "state": ServoState::from_u32(s.state).name(),
        "cycle": s.cycle,
        "cycles": s.cycles,
        "law": get_str(&s.law),
        "rate_hz": s.rate_hz,
        "clock": if s.clock == 1 { "lockstep" } else { "realtime" },
        "realtime_ok": s.realtime_ok == 1,
        "gains_version": s.gains_version,
        "fault_active": s.fault_active == 1,
        "last_fault": FaultCause::from_u32(s.last_fault).name(),
        "fault_cycle": s.fault_cycle,
        "fault_detail": get_str(&s.fault_detail),
        "latency": stats_json(&s.latency),
        "compute": stats_json(&s.compute),
        "overruns": s.overruns,
        "missed_samples": s.missed_samples,
        "late_samples": s.late_samples,
        "out_of_sequence": s.out_of_sequence,
        "non_finite": s.non_finite,
        "stale_setpoints": s.stale_setpoints,
        "loop_allocations": s.loop_allocations,
        "position_m": s.position_m,
        "error_m": s.error_m,
        "command_n": s.command_n,
    })
}

fn print_status(axis: &str, s: &StatusSample) {
    let us = |ns: u64| ns as f64 / 1e3;
    let line = |name: &str, d: &DurationStats| {
        println!(
            "{name:<10} min {:.1} µs  mean {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  ({} samples)",
            us(d.min_ns),
            us(d.mean_ns),
            us(d.p99_ns),
            us(d.p999_ns),
            us(d.max_ns),
            d.count
        )
    };
    println!(
        "axis {axis}: {}  cycle {}  law {}  {:.0} Hz {}  rt {}",
        ServoState::from_u32(s.state).name(),
        s.cycle,
        get_str(&s.law),
        s.rate_hz,
        if s.clock == 1 { "lockstep" } else { "realtime" },
        if s.realtime_ok == 1 {
            "ok"
        } else {
            "NOT granted"
        }
    );
    line("wake-up", &s.latency);
    line("compute", &s.compute);
    println!(
        "overruns {}  missed {}  late {}  out-of-sequence {}  non-finite {}  loop allocations {}",
        s.overruns,
        s.missed_samples,
        s.late_samples,
        s.out_of_sequence,
        s.non_finite,
        s.loop_allocations
    );
    println!(
        "position {:.9} m  error {:.3e} m  command {:.3} N  gains v{}",
        s.position_m, s.error_m, s.command_n, s.gains_version
    );
    if s.last_fault != 0 {
        println!(
            "fault: {}{}",
            get_str(&s.fault_detail),
            if s.fault_active == 1 {
                " (active: reset to clear)"
            } else {
                " (cleared)"
            }
        );
    }
}
