//! servo-daemon: runs a control law of `control` at a fixed rate in a pinned SCHED_FIFO
//! thread against a plant process over iceoryx2: paced by the plant's samples, its own
//! timer, or in lockstep.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use clap::{Parser, ValueEnum};
use ipc_types::ClockKind;
use servo_daemon::config::{self, ClockSetting, Config, WakeSetting};
use servo_daemon::control_plane::{self, Identity};
use servo_daemon::gains_service::{self, GainsService};
use servo_daemon::gains_store::{GainsStore, Opened};
use servo_daemon::servo_loop::{self, Clock, PlantWake, Servo, ServoParams};
use servo_daemon::shared::Shared;
use servo_daemon::{ports, trace};
use servo_rt::{RtReport, RtRequest};
use tracing::{info, warn};

#[global_allocator]
static GLOBAL: servo_rt::alloc::CountingAlloc = servo_rt::alloc::CountingAlloc;

/// Runs a servo loop (ISMC, PFVSTA and their baselines) for one axis against a plant over iceoryx2.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The daemon's TOML config (see deploy/config/).
    #[arg(long)]
    config: PathBuf,
    /// What paces the loop: the plant's samples (`plant`), the loop's own absolute-time
    /// timer (`timer`), or each sample as fast as the plant answers (`lockstep`, with
    /// `plant-emulator --clock lockstep`). Default: the config's `realtime.clock`.
    #[arg(long, value_enum)]
    clock: Option<ClockArg>,
    /// Exit non-zero if SCHED_FIFO, pinning or memory locking is refused.
    #[arg(long)]
    require_rt: bool,
    /// Where the committed gains and their history are kept (AXIS.gains.json). Default:
    /// $STATE_DIRECTORY (systemd's StateDirectory=); without either they are not persisted.
    #[arg(long, env = "STATE_DIRECTORY")]
    state_dir: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ClockArg {
    Plant,
    Timer,
    Lockstep,
}

fn main() -> ExitCode {
    servo_rt::logging::init();
    let cli = Cli::parse();
    servo_rt::logging::exit_code(run(&cli))
}

fn run(cli: &Cli) -> Result<(), String> {
    let cfg = config::load(&cli.config).map_err(|e| e.to_string())?;
    let axis = cfg.file.axis.clone();
    let stop = servo_rt::signals::install();
    let plane = ports::plane(&axis).map_err(|e| e.to_string())?;
    let mut report = RtReport::default();
    if cfg.file.realtime.lock_memory {
        servo_rt::thread::lock_memory(&mut report);
    }
    let shared = Arc::new(Shared::new(stop));
    let clock_kind = clock_kind(cli, &cfg);
    let envelope = &cfg.file.gain_envelope;
    let (store, opened) = GainsStore::open(cli.state_dir.as_deref(), &axis, envelope, &cfg.law);
    let start = store.committed(envelope, &cfg.law);
    match (&opened, start) {
        (Opened::Committed(_), Some((g, v))) => info!(
            "{}: v{v}, {} (over the config's)",
            opened.line(),
            gains_service::show(g.params())
        ),
        (Opened::Rejected { .. }, _) => warn!("{}", opened.line()),
        _ => info!("{}", opened.line()),
    }
    let (handle, loop_report) =
        spawn_loop(&cfg, clock(clock_kind, &cfg), Arc::clone(&shared), start)?;
    report.merge(loop_report);
    if !report.ok() {
        let why = report.reasons();
        if cli.require_rt {
            stop.store(true, Ordering::Relaxed);
            let _ = handle.join();
            return Err(format!(
                "real-time setup refused ({why}) and --require-rt is set"
            ));
        }
        warn!("real-time setup incomplete ({why}); running without it");
    }
    let trace_thread = trace::spawn(&axis, Arc::clone(&shared))?;
    info!(
        "servo-daemon: axis {axis}, law {}, {} Hz, {} clock, loop thread {} (disabled until enabled)",
        ipc_types::law_name(cfg.law_kind, cfg.law_mode),
        1.0 / cfg.period_s,
        clock_kind,
        shared.tele.loop_tid.load(Ordering::Relaxed)
    );
    let id = Identity {
        law: cfg.law_kind,
        law_mode: cfg.law_mode,
        rate_hz: 1.0 / cfg.period_s,
        clock: clock_kind,
        realtime_ok: report.ok(),
        position_limit_m: cfg.file.limits.position_m,
        profiles: cfg.profiles.clone(),
        scans: cfg.scans.clone(),
        envelope: cfg.file.gain_envelope.clone(),
        excitation: cfg.file.excitation,
    };
    let mut gains = GainsService::new(
        cfg.file.gain_envelope.clone(),
        cfg.file.tuning.lease_max_ms,
        store,
        cfg.law.clone(),
        cfg.law_kind,
    );
    control_plane::run(
        &plane.servers,
        &plane.status,
        &shared,
        &id,
        &mut gains,
        servo_rt::alloc::counted,
    );
    let _ = handle.join();
    let _ = trace_thread.join();
    info!(
        "servo-daemon: stopped: safe command sent, {} cycles",
        shared.tele.cycles.load(Ordering::Relaxed)
    );
    if clock_kind == ClockKind::Lockstep {
        info!("servo-daemon: lockstep, {}", shared.tele.lockstep_summary());
    }
    Ok(())
}

fn clock_kind(cli: &Cli, cfg: &Config) -> ClockKind {
    match cli.clock {
        Some(ClockArg::Plant) => ClockKind::Plant,
        Some(ClockArg::Timer) => ClockKind::Timer,
        Some(ClockArg::Lockstep) => ClockKind::Lockstep,
        None => match cfg.file.realtime.clock {
            ClockSetting::Plant => ClockKind::Plant,
            ClockSetting::Timer => ClockKind::Timer,
        },
    }
}

fn clock(kind: ClockKind, cfg: &Config) -> Clock {
    let rt = &cfg.file.realtime;
    let period_ns = (cfg.period_s * 1e9).round() as u64;
    match kind {
        ClockKind::Plant => Clock::Plant {
            period_ns,
            wake: match rt.wake {
                WakeSetting::Poll => PlantWake::Poll {
                    early_ns: cfg.wake_early_ns(),
                    spin_ns: rt.poll_spin_us * 1000,
                    sleep_ns: rt.poll_sleep_us * 1000,
                },
                WakeSetting::Event => PlantWake::Event,
            },
        },
        ClockKind::Timer => Clock::Timer { period_ns },
        ClockKind::Lockstep => Clock::Lockstep {
            timeout_ns: cfg.file.watchdog.lockstep_timeout_ms * 1_000_000,
            spin_ns: rt.poll_spin_us * 1000,
            sleep_ns: rt.poll_sleep_us * 1000,
        },
    }
}

/// Starts the loop thread: real-time set-up, its ports, then the loop on the committed
/// gains `start` (the config's if none). Returns once the thread is set up, with what its
/// set-up was refused.
fn spawn_loop(
    cfg: &Config,
    clock: Clock,
    shared: Arc<Shared>,
    start: Option<(control::law_params::CheckedParams, u64)>,
) -> Result<(std::thread::JoinHandle<()>, RtReport), String> {
    let params = ServoParams::from_config(cfg);
    let rt = RtRequest {
        cpu: cfg.file.realtime.cpu,
        priority: cfg.file.realtime.priority,
        prefault_stack_bytes: if cfg.file.realtime.lock_memory {
            512 * 1024
        } else {
            0
        },
    };
    let (law, axis) = (cfg.law.clone(), cfg.file.axis.clone());
    let (tx, rx) = std::sync::mpsc::channel::<Result<RtReport, String>>();
    let handle = std::thread::Builder::new()
        .name("servo-loop".into())
        .stack_size(1 << 20)
        .spawn(move || {
            let report = servo_rt::thread::setup_current(rt);
            let event = matches!(
                clock,
                Clock::Plant {
                    wake: PlantWake::Event,
                    ..
                }
            );
            let ports = match ports::loop_ports(&axis, params.stream, event) {
                Ok(p) => p,
                Err(e) => {
                    let _ = tx.send(Err(e.to_string()));
                    return;
                }
            };
            shared
                .tele
                .loop_tid
                .store(servo_rt::thread::gettid(), Ordering::Relaxed);
            let _ = tx.send(Ok(report));
            let mut servo =
                Servo::new(params, law).with_excitation_table(Arc::clone(&shared.excitation));
            if let Some((gains, version)) = start {
                // The store checked them against the envelope for this law.
                let _ = servo.start_on(gains, version);
            }
            servo_loop::run(&ports, clock, &mut servo, &shared);
            servo_rt::alloc::count_this_thread(false);
        })
        .map_err(|e| format!("cannot start the loop thread: {e}"))?;
    let report = rx
        .recv()
        .map_err(|_| "the loop thread died during set-up".to_string())??;
    Ok((handle, report))
}
