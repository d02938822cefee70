//! plant-emulator: emulates the plant of one axis (the seed-000 wafer stage or the seed-002
//! linear-motor stage) behind the same iceoryx2 services a hardware I/O adapter would serve.

use plant_emulator::{adapter, config, emulated};

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tracing::{error, info, warn};

/// Emulates a motion stage (model, disturbances, seeded noise, fault injection) for a servo-daemon, over iceoryx2.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The emulator's TOML config (see deploy/config/).
    #[arg(long)]
    config: PathBuf,
    /// Speak another protocol version (tests of the version check only).
    #[arg(long, hide = true, default_value_t = ipc_types::PROTOCOL_VERSION)]
    protocol_version: u32,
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
    let config = config::load(&cli.config).map_err(|e| e.to_string())?;
    let shown = cli.config.display();
    let (mut stage, period_s) =
        emulated::EmulatedStage::build(&config).map_err(|e| format!("{shown}: {e}"))?;
    let axis = &config.file.axis;
    let stop = ipc_types::signals::install();
    // 1 ns timer slack: the default 50 µs would be added to every poll sleep.
    // SAFETY: prctl with an integer argument.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
    realtime(&config.file.realtime);

    ipc_types::services::cleanup_and_count_alive("");
    let node =
        ipc_types::services::node(&format!("plant-emulator.{axis}")).map_err(|e| e.to_string())?;
    let encoder = ipc_types::services::encoder_publisher(&node, axis, cli.protocol_version)
        .map_err(|e| e.to_string())?;
    // The command channel is created by the daemon: open it now if it exists, else retry.
    let protocol = cli.protocol_version;
    let mut reader =
        ipc_types::services::command_reader(&node, axis, protocol).map_err(|e| e.to_string())?;
    let mut last_try = std::time::Instant::now();
    let mut failure: Option<String> = None;

    let timing = adapter::Timing {
        period_ns: (period_s * 1e9).round() as u64,
        command_timeout_cycles: config.file.watchdog.command_timeout_cycles,
        spin_ns: config.file.poll.spin_us * 1000,
        sleep_ns: config.file.poll.sleep_us * 1000,
    };
    let mut faults = emulated::FaultInjector::new(config.file.fault.clone(), period_s);
    info!(
        "plant-emulator: axis {axis}, model {}, period {:.1} µs, zero force after {} cycles without a command",
        config.file.plant.model,
        period_s * 1e6,
        timing.command_timeout_cycles
    );
    // A daemon that stopped commanding is gone: close the reader so that its blackboard can
    // go away and a new daemon can create a fresh one (the plant contract).
    let mut last_cycle = u64::MAX;
    let mut last_change = std::time::Instant::now();
    let give_up = std::time::Duration::from_nanos(timing.period_ns * timing.command_timeout_cycles);
    let newest_command = || {
        if let Some(r) = &reader {
            let c = r.read().cycle;
            if c != last_cycle {
                last_cycle = c;
                last_change = std::time::Instant::now();
            } else if last_change.elapsed() > give_up {
                reader = None;
                last_try = std::time::Instant::now();
            }
        }
        if reader.is_none()
            && failure.is_none()
            && last_try.elapsed() >= std::time::Duration::from_millis(10)
        {
            last_try = std::time::Instant::now();
            ipc_types::services::cleanup_and_count_alive("");
            match ipc_types::services::command_reader(&node, axis, protocol) {
                Ok(r) => {
                    reader = r;
                    last_change = std::time::Instant::now();
                }
                Err(e) => {
                    failure = Some(e.to_string());
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }
        reader.as_ref().map(|r| r.read())
    };
    let counters = adapter::run(
        &mut stage,
        &mut faults,
        &encoder,
        newest_command,
        timing,
        stop,
        |ev| match ev {
            adapter::Event::CommandsLost { cycle } => {
                warn!(
                    "no command for cycle {cycle} within {} cycles: zero force",
                    timing.command_timeout_cycles
                )
            }
            adapter::Event::CommandsResumed { cycle } => info!("commands resumed at cycle {cycle}"),
        },
    );
    info!(
        "plant-emulator: stopped: {} samples, {} commands, {} zero-force periods",
        counters.samples, counters.commands, counters.zero_force_periods
    );
    match failure {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Pins the emulator and raises it to SCHED_FIFO as configured; a refusal is one warning.
fn realtime(rt: &config::RealtimeSection) {
    if let Some(cpu) = rt.cpu {
        // SAFETY: a zeroed cpu_set_t with one bit set, passed by pointer with its size.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            warn!(
                "pinning to core {cpu} refused: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    if let Some(p) = rt.priority {
        let param = libc::sched_param {
            sched_priority: i32::from(p),
        };
        // SAFETY: plain syscall on this thread with a valid parameter.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            warn!(
                "SCHED_FIFO {p} refused: {}; running without it",
                std::io::Error::last_os_error()
            );
        }
    }
}
