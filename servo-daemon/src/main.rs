//! servo-daemon: runs a control law of `control` at a fixed rate in a pinned SCHED_FIFO
//! thread against a plant process over iceoryx2, in realtime or lockstep clock.

mod alloc;
mod config;
mod control_plane;
mod notify;
mod rt;
mod servo_loop;
mod shared;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use clap::{Parser, ValueEnum};
use ipc_types::{PROTOCOL_VERSION, services};
use tracing::{error, info, warn};

#[global_allocator]
static GLOBAL: alloc::CountingAlloc = alloc::CountingAlloc;

/// Runs a servo loop (ISMC, PFVSTA and their baselines) for one axis against a plant over iceoryx2.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The daemon's TOML config (see deploy/config/).
    #[arg(long)]
    config: PathBuf,
    /// What paces the loop: an absolute-time timer, or the plant's next sample.
    #[arg(long, value_enum, default_value_t = ClockArg::Realtime)]
    clock: ClockArg,
    /// Exit non-zero if SCHED_FIFO, pinning or memory locking is refused.
    #[arg(long)]
    require_rt: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ClockArg {
    Realtime,
    Lockstep,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    let cli = Cli::parse();
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            error!("{e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: &Cli) -> Result<(), String> {
    let cfg = config::load(&cli.config).map_err(|e| e.to_string())?;
    let axis = cfg.file.axis.clone();
    let stop = ipc_types::signals::install();

    // One daemon per axis: clean up after dead processes, then refuse if one is alive.
    let node_name = format!("servo-daemon.{axis}");
    if services::cleanup_and_count_alive(&node_name) > 0 {
        return Err(format!(
            "axis {axis} already has a running servo-daemon; stop it before starting another"
        ));
    }
    let node = services::node(&node_name).map_err(|e| e.to_string())?;
    let server = services::control_server(&node, &axis, PROTOCOL_VERSION).map_err(|e| match e {
        ipc_types::IpcError::Full { .. } => {
            format!("axis {axis} already has a running servo-daemon (its control service is taken)")
        }
        e => e.to_string(),
    })?;
    let gains =
        services::gains_server(&node, &axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;
    let status =
        services::status_publisher(&node, &axis, PROTOCOL_VERSION).map_err(|e| e.to_string())?;

    let mut report = rt::RtReport::default();
    if cfg.file.realtime.lock_memory {
        rt::lock_memory(&mut report);
    }
    let shared = Arc::new(shared::Shared::new(stop));
    let period_ns = (cfg.period_s * 1e9).round() as u64;
    let clock = match cli.clock {
        ClockArg::Realtime => servo_loop::Clock::Realtime { period_ns },
        ClockArg::Lockstep => servo_loop::Clock::Lockstep {
            timeout_ns: cfg.file.watchdog.lockstep_timeout_ms * 1_000_000,
            spin_ns: cfg.file.realtime.lockstep_spin_us * 1000,
            sleep_ns: cfg.file.realtime.lockstep_sleep_us * 1000,
        },
    };
    let params = servo_loop::ServoParams {
        period_s: cfg.period_s,
        safe_n: cfg.file.safe.command_n,
        max_bad_cycles: cfg.file.watchdog.max_bad_cycles,
        max_sample_age_ns: cfg.file.watchdog.max_sample_age_us * 1000,
        position_limit_m: cfg.file.limits.position_m,
        error_limit_m: cfg.file.limits.error_m,
        command_limit_n: cfg.file.limits.command_n,
        stream: cfg.file.setpoint.source == config::SetpointSource::Stream,
        stream_max_age_ns: cfg.file.setpoint.stream_max_age_us * 1000,
    };
    let (tx, rx) = std::sync::mpsc::channel::<Result<rt::RtReport, String>>();
    let loop_shared = Arc::clone(&shared);
    let rt_cfg = cfg.file.realtime.clone();
    let law = cfg.law.clone();
    let loop_axis = axis.clone();
    let stream = params.stream;
    let handle = std::thread::Builder::new()
        .name("servo-loop".into())
        .stack_size(1 << 20)
        .spawn(move || {
            let mut report = rt::RtReport::default();
            rt::setup_thread(rt_cfg.cpu, rt_cfg.priority, &mut report);
            if rt_cfg.lock_memory {
                rt::prefault_stack(512 * 1024);
            }
            let ports = (|| -> Result<(_, servo_loop::LoopPorts), ipc_types::IpcError> {
                let node = services::node(&format!("servo-loop.{loop_axis}"))?;
                let ports = servo_loop::LoopPorts {
                    encoder: services::encoder_subscriber(&node, &loop_axis, PROTOCOL_VERSION)?,
                    command: services::command_writer(&node, &loop_axis, PROTOCOL_VERSION)?,
                    setpoint: if stream {
                        Some(services::setpoint_subscriber(
                            &node,
                            &loop_axis,
                            PROTOCOL_VERSION,
                        )?)
                    } else {
                        None
                    },
                };
                Ok((node, ports))
            })();
            let (_node, ports) = match ports {
                Ok(p) => p,
                Err(e) => {
                    let _ = tx.send(Err(e.to_string()));
                    return;
                }
            };
            loop_shared
                .tele
                .loop_tid
                .store(rt::gettid(), Ordering::Relaxed);
            let _ = tx.send(Ok(report));
            let mut servo = servo_loop::Servo::new(params, law);
            servo_loop::run(&ports, clock, &mut servo, &loop_shared);
            alloc::set_loop_thread(false);
        })
        .map_err(|e| format!("cannot start the loop thread: {e}"))?;
    let thread_report = rx
        .recv()
        .map_err(|_| "the loop thread died during set-up".to_string())??;
    report.refused.extend(thread_report.refused);
    if !report.ok() {
        let why = report.refused.join("; ");
        if cli.require_rt {
            stop.store(true, Ordering::Relaxed);
            let _ = handle.join();
            return Err(format!(
                "real-time setup refused ({why}) and --require-rt is set"
            ));
        }
        warn!("real-time setup incomplete ({why}); running without it");
    }
    let trace_thread = spawn_trace_thread(&axis, Arc::clone(&shared))?;
    let clock_name = match cli.clock {
        ClockArg::Realtime => "realtime",
        ClockArg::Lockstep => "lockstep",
    };
    info!(
        "servo-daemon: axis {axis}, law {}, {} Hz, {clock_name} clock, loop thread {} (disabled until enabled)",
        cfg.law_name,
        1.0 / cfg.period_s,
        shared.tele.loop_tid.load(Ordering::Relaxed)
    );
    let id = control_plane::Identity {
        law: cfg.law_name.clone(),
        rate_hz: 1.0 / cfg.period_s,
        clock: (cli.clock == ClockArg::Lockstep) as u32,
        realtime_ok: report.ok(),
        position_limit_m: cfg.file.limits.position_m,
        profiles: cfg.profiles.clone(),
        envelope: cfg.file.gain_envelope,
    };
    let servers = control_plane::Servers {
        control: server,
        gains,
    };
    let initial_gains = cfg.law.ismc_gains();
    control_plane::run(
        &servers,
        &status,
        &shared,
        &id,
        initial_gains,
        alloc::loop_allocations,
    );
    let _ = handle.join();
    let _ = trace_thread.join();
    info!(
        "servo-daemon: stopped: safe command sent, {} cycles",
        shared.tele.cycles.load(Ordering::Relaxed)
    );
    if cli.clock == ClockArg::Lockstep {
        let us = |ns: u64| ns as f64 / 1e3;
        let line = |d: ipc_types::DurationStats| {
            format!(
                "p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs, mean {:.3} µs",
                us(d.p50_ns),
                us(d.p99_ns),
                us(d.p999_ns),
                us(d.max_ns),
                us(d.mean_ns)
            )
        };
        let (rt, cycle) = (
            shared.tele.round_trip.stats(),
            shared.tele.lockstep_cycle.stats(),
        );
        info!(
            "servo-daemon: lockstep, {} enabled cycles: round trip (command written → answering sample received) {}; cycle (wake-up → wake-up) {}",
            rt.count,
            line(rt),
            line(cycle)
        );
    }
    Ok(())
}

/// The trace thread: publishes the loop's trace samples from the lock-free queue.
fn spawn_trace_thread(
    axis: &str,
    shared: Arc<shared::Shared>,
) -> Result<std::thread::JoinHandle<()>, String> {
    let axis = axis.to_string();
    let (tx, rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let handle = std::thread::Builder::new()
        .name("servo-trace".into())
        .spawn(move || {
            let setup = (|| -> Result<_, ipc_types::IpcError> {
                let node = services::node(&format!("servo-trace.{axis}"))?;
                let publ = services::trace_publisher(&node, &axis, PROTOCOL_VERSION)?;
                Ok((node, publ))
            })();
            let (_node, publ) = match setup {
                Ok(p) => {
                    let _ = tx.send(Ok(()));
                    p
                }
                Err(e) => {
                    let _ = tx.send(Err(e.to_string()));
                    return;
                }
            };
            loop {
                let stopping = shared.stop.load(Ordering::Relaxed);
                while let Some(t) = shared.trace.pop() {
                    let _ = publ.send_copy(t);
                }
                if stopping {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_micros(100));
            }
        })
        .map_err(|e| format!("cannot start the trace thread: {e}"))?;
    rx.recv()
        .map_err(|_| "the trace thread died during set-up".to_string())??;
    Ok(handle)
}
