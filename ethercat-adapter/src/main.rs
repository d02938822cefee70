//! ethercat-adapter: drives one axis's servo drive over EtherCAT (CiA 402, CST) for a
//! servo-daemon, over iceoryx2; or lists the SubDevices of a bus (`probe`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;

use clap::{Parser, Subcommand};
use crossbeam_queue::ArrayQueue;
use ethercat_adapter::bus::{Bus, SubDeviceInfo};
use ethercat_adapter::drive::{DriveEvent, EthercatDrive, Frames};
use ethercat_adapter::pdo::{Layout, Object};
use ethercat_adapter::scaling::Scaling;
use ethercat_adapter::stats::{BusTimes, CycleTimes};
use ethercat_adapter::{config, drive};
use plant_emulator::adapter;
use tracing::{info, warn};

#[global_allocator]
static GLOBAL: servo_rt::alloc::CountingAlloc = servo_rt::alloc::CountingAlloc;

/// Plant side of one axis on an EtherCAT CiA 402 drive (cyclic synchronous torque).
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The adapter's TOML config (see deploy/config/).
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Lists the SubDevices on a bus and their PDO assignment (read by SDO), as a user does
    /// before writing a config.
    Probe {
        /// The network interface of the EtherCAT segment.
        #[arg(long)]
        interface: String,
    },
}

fn main() -> ExitCode {
    servo_rt::logging::init();
    let cli = Cli::parse();
    let r = match (&cli.command, &cli.config) {
        (Some(Command::Probe { interface }), _) => probe(interface),
        (None, Some(c)) => run(c),
        (None, None) => Err("--config FILE is required".into()),
    };
    servo_rt::logging::exit_code(r)
}

fn pdo_lines(sd: &SubDeviceInfo) -> Vec<String> {
    let mut lines = Vec::new();
    for (assign, list) in &sd.pdos {
        for (pdo, entries) in list {
            let e: Vec<String> = entries
                .iter()
                .map(|m| format!("{:#06x}:{:02x} {} bits", m >> 16, (m >> 8) & 0xff, m & 0xff))
                .collect();
            lines.push(format!(
                "  {assign:#06x} → PDO {pdo:#06x}: {}",
                e.join(", ")
            ));
        }
    }
    lines
}

fn identity_line(sd: &SubDeviceInfo) -> String {
    let (v, p, r, s) = sd.identity;
    format!(
        "SubDevice {} at {:#06x}: {:?}, vendor {v:#010x}, product {p:#010x}, revision {r:#010x}, serial {s:#010x}, {}",
        sd.position,
        sd.address,
        sd.name,
        if sd.dc {
            "distributed clock"
        } else {
            "no distributed clock"
        }
    )
}

fn probe(interface: &str) -> Result<(), String> {
    let mut bus = Bus::scan(interface)?;
    for sd in bus.describe()? {
        println!("{}", identity_line(&sd));
        for l in pdo_lines(&sd) {
            println!("{l}");
        }
    }
    Ok(())
}

fn entries(list: &[Object]) -> Vec<u32> {
    list.iter().map(|o| o.mapping_entry()).collect()
}

fn log_drive_event(ev: &DriveEvent) {
    match ev {
        DriveEvent::State {
            from,
            to,
            error_code,
        } if *error_code != 0 => warn!(
            "drive: {} → {} (error code {error_code:#06x})",
            from.name(),
            to.name()
        ),
        DriveEvent::State { from, to, .. } => info!("drive: {} → {}", from.name(), to.name()),
        DriveEvent::BusFault(x) => warn!("bus: {x:?}: samples flagged BUS_FAULT until it is back"),
        DriveEvent::BusBack(n) => info!("bus: back after {n} bad cycles"),
        // Routed to the histograms, not here.
        DriveEvent::Cycle(_) => {}
    }
}

fn run(path: &std::path::Path) -> Result<(), String> {
    let cfg = config::load(path).map_err(|e| e.to_string())?;
    let f = &cfg.file;
    let at = f.drive.position;
    let mut bus = Bus::scan(&f.interface)?;
    let subdevices = bus.describe()?;
    let sd = subdevices.get(usize::from(at)).ok_or(format!(
        "{}: drive.position: no SubDevice {at} on {} ({} found)",
        path.display(),
        f.interface,
        subdevices.len()
    ))?;
    info!("{}", identity_line(sd));
    // The PDO assignment is written in PreOp, then read back as the drive holds it.
    bus.assign_pdo(at, 0x1c12, 0x1600, &entries(&cfg.rx))?;
    bus.assign_pdo(at, 0x1c13, 0x1a00, &entries(&cfg.tx))?;
    bus.sdo_write_i8(at, 0x6060, drive::MODE_CST)?;
    let rated_mnm = bus.sdo_read_u32(at, 0x6076)?;
    if rated_mnm == 0 {
        return Err(format!(
            "{}: rated torque 0x6076 reads 0: cannot scale the torque",
            sd.name
        ));
    }
    for l in pdo_lines(&bus.describe()?[usize::from(at)]) {
        info!("PDO assignment read back:{l}");
    }
    let scaling = Scaling::new(
        f.drive.counts_per_m,
        rated_mnm,
        f.drive.force_per_nm,
        f.drive.max_force_n,
    );
    let period_ns = cfg.period_ns();
    let reply_ns = (period_ns as f64 * f.bus.reply_timeout_fraction) as u64;
    let sync0_ns = match f.bus.distributed_clocks {
        config::DcMode::Sync0 if sd.dc => Some(period_ns),
        config::DcMode::Sync0 => {
            warn!(
                "{}: bus.distributed_clocks = \"sync0\" but {} has no distributed clock: free run (the drive cycles on our frames)",
                path.display(),
                sd.name
            );
            None
        }
        config::DcMode::Off => None,
    };
    let cyclic = bus.into_op(reply_ns, sync0_ns)?;
    if let Some(s) = cyclic.sync0() {
        let r = s.readback;
        info!(
            "DC: SYNC0 cycle time {} ns, activation {:#04x}, start {} ns (read back from 0x09A0, 0x0981, 0x0990); our cycle starts on its edges (DC time − ours {} ns)",
            r.cycle_ns, r.activation, r.start_ns, s.offset_ns
        );
        if u64::from(r.cycle_ns) != period_ns || r.activation & 0x03 != 0x03 {
            return Err(format!(
                "{}: SYNC0 reads back cycle time {} ns, activation {:#04x}: not the {period_ns} ns configured",
                sd.name, r.cycle_ns, r.activation
            ));
        }
    }
    let cyclic_on_dc = cyclic.sync0().is_some();
    // Two frames only where the drive applies its outputs on SYNC0 (the config asks for it
    // with SYNC0; a drive without DC was warned of above).
    let frames = match f.bus.frames_per_cycle {
        2 if cyclic_on_dc => Frames::Two,
        _ => Frames::One,
    };
    let layout = Layout::new(&cfg.rx, &cfg.tx);
    if cyclic.lengths(at) != Some(layout.lengths()) {
        return Err(format!(
            "{}: process data of {:?} (outputs, inputs) bytes, the config maps {:?}",
            sd.name,
            cyclic.lengths(at),
            layout.lengths()
        ));
    }
    info!(
        "bus in Op: {} Hz, {} per cycle, {}, reply timeout {} µs, {:.3} N per per mille of torque",
        f.rate_hz,
        match frames {
            Frames::One => "one frame",
            Frames::Two => "two frames (inputs, then the command as it comes)",
        },
        if cyclic_on_dc {
            "on DC SYNC0"
        } else {
            "free run"
        },
        reply_ns / 1000,
        scaling.n_per_permille
    );

    let stop = servo_rt::signals::install();
    let timeout_cycles = f.watchdog.command_timeout_cycles;
    let events = adapter::EventThread::spawn(stop, |ev| info!("{ev:?}"));
    let drive_events = Arc::new(ArrayQueue::<DriveEvent>::new(256));
    // Each cycle's timing (a few seconds of a stalled logger's worth), for the histograms.
    let cycle_times = Arc::new(ArrayQueue::<CycleTimes>::new(16_384));
    let report_every = std::time::Duration::from_secs_f64(f.bus.report_every_s);
    let logger = {
        let (q, t) = (Arc::clone(&drive_events), Arc::clone(&cycle_times));
        std::thread::spawn(move || {
            let mut times = BusTimes::default();
            let mut reported = std::time::Instant::now();
            while !stop.load(Ordering::Relaxed) || !q.is_empty() || !t.is_empty() {
                while let Some(ev) = q.pop() {
                    log_drive_event(&ev);
                }
                while let Some(c) = t.pop() {
                    times.record(&c);
                }
                if reported.elapsed() >= report_every {
                    reported = std::time::Instant::now();
                    for l in times.lines() {
                        info!("so far, {l}");
                    }
                }
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            times
        })
    };
    adapter::setup_realtime(f.realtime);
    ipc_types::services::cleanup_and_count_alive("");
    let node = ipc_types::services::node(&format!("ethercat-adapter.{}", f.axis))
        .map_err(|e| e.to_string())?;
    let ports = ipc_types::AxisPorts::new(&node, &f.axis);
    let out = adapter::SampleOut::open(&ports).map_err(|e| e.to_string())?;
    let timing = adapter::Timing {
        period_ns,
        command_timeout_cycles: timeout_cycles,
        pace: adapter::Pace::Own,
    };
    let give_up = std::time::Duration::from_nanos(period_ns * timeout_cycles);
    let mut link = adapter::CommandLink::open(&ports, give_up).map_err(|e| e.to_string())?;
    let (q, t) = (Arc::clone(&drive_events), Arc::clone(&cycle_times));
    let mut hw = EthercatDrive::new(
        cyclic,
        at,
        layout,
        scaling,
        f.drive.safe.action(),
        frames,
        period_ns,
        move |ev| {
            // Full queues drop (the log thread stalled): the cycle never waits for it.
            let _ = match ev {
                DriveEvent::Cycle(c) => t.push(c).map_err(drop),
                ev => q.push(ev).map_err(drop),
            };
        },
    );
    info!(
        "ethercat-adapter: axis {}, {} on {}",
        f.axis, sd.name, f.interface
    );
    // The bus cycles allocate nothing from here: `EthercatDrive` counts them. (iceoryx2
    // 0.10's `send_copy` allocates one small Rc per sample, in the plant side's contract
    // code as in the emulator; ipc-types' allocation test leaves sending out too.)
    let c = adapter::run_and_join(
        &mut hw,
        &mut adapter::PassThrough,
        &out,
        &mut link,
        timing,
        stop,
        events,
    )
    .map_err(|e| e.to_string());
    let times = logger
        .join()
        .map_err(|_| "the log thread panicked".to_string())?;
    let c = c?;
    let b = hw.counters;
    info!(
        "ethercat-adapter: stopped: {} samples, {} commands ({} late); bus {} cycles, {} lost frames, {} wrong working counters, {} cycles out of Op, {} requests back to Op, {} command frames ({} lost); bus cycle allocations {}",
        c.samples,
        c.commands,
        c.late_commands,
        b.cycles,
        b.lost_frames,
        b.wrong_wkc,
        b.not_op,
        b.op_requests,
        b.command_frames,
        b.command_frames_lost,
        servo_rt::alloc::counted()
    );
    for l in times.lines() {
        info!("{l}");
    }
    Ok(())
}
