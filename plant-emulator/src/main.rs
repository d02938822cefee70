//! plant-emulator: emulates the plant of one axis (the seed-000 wafer stage or the seed-002
//! linear-motor stage) behind the same iceoryx2 services a hardware I/O adapter would serve.

use plant_emulator::{adapter, config, emulated};

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use tracing::{info, warn};

/// Emulates a motion stage (model, disturbances, seeded noise, fault injection) for a servo-daemon, over iceoryx2.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The emulator's TOML config (see deploy/config/).
    #[arg(long)]
    config: PathBuf,
    /// Who paces the cycles: the plant's own timer, as hardware does (`realtime`), or each
    /// sample waiting for the daemon's command of the one before (`lockstep`, with
    /// `servo-daemon --clock lockstep`: bit-identical runs).
    #[arg(long, value_enum, default_value_t = ClockArg::Realtime)]
    clock: ClockArg,
    /// Speak another protocol version (tests of the version check only).
    #[arg(long, hide = true, default_value_t = ipc_types::PROTOCOL_VERSION)]
    protocol_version: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ClockArg {
    Realtime,
    Lockstep,
}

fn main() -> ExitCode {
    servo_rt::logging::init();
    let cli = Cli::parse();
    servo_rt::logging::exit_code(run(&cli))
}

fn run(cli: &Cli) -> Result<(), String> {
    let config = config::load(&cli.config).map_err(|e| e.to_string())?;
    let shown = cli.config.display();
    let (mut stage, period_s) =
        emulated::EmulatedStage::build(&config).map_err(|e| format!("{shown}: {e}"))?;
    let axis = &config.file.axis;
    let stop = servo_rt::signals::install();
    // The cycle never logs: its events go through a queue to a thread that does.
    let timeout_cycles = config.file.watchdog.command_timeout_cycles;
    let events = adapter::EventThread::spawn(stop, move |ev| log_event(ev, timeout_cycles));
    adapter::setup_realtime(config.file.realtime);

    ipc_types::services::cleanup_and_count_alive("");
    let node =
        ipc_types::services::node(&format!("plant-emulator.{axis}")).map_err(|e| e.to_string())?;
    let ports = ipc_types::AxisPorts::with_protocol(&node, axis, cli.protocol_version);
    // One plant side per axis: a second would interleave its samples with the first's.
    let out = adapter::SampleOut::open(&ports).map_err(|e| e.to_string())?;
    let period_ns = (period_s * 1e9).round() as u64;
    let timing = adapter::Timing {
        period_ns,
        command_timeout_cycles: timeout_cycles,
        pace: match cli.clock {
            ClockArg::Realtime => adapter::Pace::Own,
            ClockArg::Lockstep => adapter::Pace::Lockstep {
                spin_ns: config.file.poll.spin_us * 1000,
                sleep_ns: config.file.poll.sleep_us * 1000,
            },
        },
    };
    // The command channel is created by the daemon: open it now if it exists, else later.
    let give_up = std::time::Duration::from_nanos(period_ns * timing.command_timeout_cycles);
    let mut link = adapter::CommandLink::open(&ports, give_up).map_err(|e| e.to_string())?;
    let mut faults = emulated::FaultInjector::new(config.file.fault.clone(), period_s);
    info!(
        "plant-emulator: axis {axis}, model {}, period {:.1} µs, {} clock, safe input after {} cycles without a command",
        config.file.plant.model,
        period_s * 1e6,
        match cli.clock {
            ClockArg::Realtime => "its own",
            ClockArg::Lockstep => "lockstep",
        },
        timing.command_timeout_cycles
    );
    let c = adapter::run_and_join(
        &mut stage,
        &mut faults,
        &out,
        &mut link,
        timing,
        stop,
        events,
    )
    .map_err(|e| e.to_string())?;
    info!(
        "plant-emulator: stopped: {} samples, {} commands ({} late), {} periods on the safe input, {} sync instants latched but not published in time, {} stalls past {} ms (taken as paused)",
        c.samples,
        c.commands,
        c.late_commands,
        c.zero_force_periods,
        c.unpublished,
        c.paused,
        adapter::MAX_CATCH_UP_NS as f64 * 1e-6
    );
    Ok(())
}

fn log_event(ev: &adapter::Event, timeout_cycles: u64) {
    match ev {
        adapter::Event::CommandsLost { cycle } => {
            warn!("no command for cycle {cycle} within {timeout_cycles} cycles: safe input")
        }
        adapter::Event::CommandsResumed { cycle } => info!("commands from cycle {cycle}"),
        adapter::Event::Reconnecting => {
            info!("the daemon stopped commanding: looking for its command channel again")
        }
    }
}
