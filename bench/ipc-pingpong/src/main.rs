//! ipc-pingpong: the bare-iceoryx2 baseline of `bench/servo-bench`.
//!
//! Two processes exchange the servo stack's own messages and nothing else: the ping side (the
//! daemon's place) writes the [`ActuatorCommand`] of round trip k and busy-polls for the
//! [`EncoderSample`] k + 1 that answers it; the pong side (the plant's place, a child process
//! the ping side starts) busy-polls for command k and answers it at once. No law, no plant
//! model, no telemetry: what is left is the IPC of one lockstep cycle, timed like the daemon
//! times its round trip (clock read before the command is written, clock read once the answer
//! is received).
//!
//! Both sides open their services with the stack's helpers in [`ipc_types::services`], so the
//! capacities, buffers and protocol check are the stack's. By default the command goes over
//! the stack's command blackboard, as in the stack; `--command-via pubsub` sends it over a
//! publish-subscribe service with the capacities of the stack's other streams instead.

use std::process::{Child, Command, ExitCode};

use clap::{Parser, ValueEnum};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::services::{self, CommandReader, CommandWriter, newest};
use ipc_types::{ActuatorCommand, AxisPorts, EncoderSample, Topic};
use servo_rt::now_ns as monotonic_ns;

/// A side gives up when its peer has not answered for this long.
const PEER_TIMEOUT_NS: u64 = 2_000_000_000;

/// Bare iceoryx2 round trips of the servo stack's messages (ActuatorCommand → EncoderSample) between two busy-polling processes.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// Measured round trips.
    #[arg(long, default_value_t = 100_000)]
    round_trips: usize,
    /// Unmeasured round trips before them.
    #[arg(long, default_value_t = 10_000)]
    warm_up: usize,
    /// How the command travels: the stack's blackboard, or publish-subscribe.
    #[arg(long, value_enum, default_value_t = Via::Blackboard)]
    command_via: Via,
    /// Core of the ping side (the daemon's side).
    #[arg(long)]
    ping_cpu: Option<usize>,
    /// SCHED_FIFO priority of the ping side.
    #[arg(long)]
    ping_priority: Option<i32>,
    /// Ping side: busy-poll this long after writing a command, then sleep between polls, µs
    /// (the daemon's lockstep default).
    #[arg(long, default_value_t = 50)]
    ping_spin_us: u64,
    /// Ping side: sleep between polls after the spin, µs.
    #[arg(long, default_value_t = 5)]
    ping_sleep_us: u64,
    /// Core of the pong side (the plant's side).
    #[arg(long)]
    pong_cpu: Option<usize>,
    /// SCHED_FIFO priority of the pong side.
    #[arg(long)]
    pong_priority: Option<i32>,
    /// Pong side: busy-poll this long after answering, then sleep between polls, µs.
    #[arg(long, default_value_t = 30)]
    pong_spin_us: u64,
    /// Pong side: sleep between polls after the spin, µs.
    #[arg(long, default_value_t = 5)]
    pong_sleep_us: u64,
    /// Print one JSON object instead of a line of text.
    #[arg(long)]
    json: bool,
    /// Run as the pong side on this axis (the ping side starts it so).
    #[arg(long, hide = true)]
    pong_axis: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Via {
    /// The stack's command blackboard (the newest command, no loan).
    Blackboard,
    /// A publish-subscribe service with the stack's stream capacities.
    Pubsub,
}

impl Via {
    /// Its command-line name.
    fn name(self) -> &'static str {
        match self {
            Via::Blackboard => "blackboard",
            Via::Pubsub => "pubsub",
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.pong_axis {
        Some(axis) => pong(&cli, axis),
        None => ping(&cli),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ipc-pingpong: {e}");
            ExitCode::FAILURE
        }
    }
}

/// The ping side's end of the command channel.
// One of it exists; unboxed, as the daemon holds its writer.
#[allow(clippy::large_enum_variant)]
enum CommandTx {
    Board(CommandWriter),
    Pub(Publisher<ipc::Service, ActuatorCommand, ()>),
}

impl CommandTx {
    fn send(&self, cmd: ActuatorCommand) -> Result<(), String> {
        match self {
            CommandTx::Board(w) => w.write(cmd),
            CommandTx::Pub(p) => {
                p.send_copy(cmd)
                    .map_err(|e| format!("command send: {e:?}"))?;
            }
        }
        Ok(())
    }
}

/// The pong side's end of the command channel.
enum CommandRx {
    Board(CommandReader),
    Sub(Subscriber<ipc::Service, ActuatorCommand, ()>),
}

impl CommandRx {
    fn newest(&self) -> Option<ActuatorCommand> {
        match self {
            CommandRx::Board(r) => Some(r.read()),
            CommandRx::Sub(s) => newest(s),
        }
    }
}

/// Busy-polls `poll` until it yields, spinning for `spin_ns` after `since`, then sleeping
/// `sleep_ns` between polls (the stack's poll); an error after [`PEER_TIMEOUT_NS`].
fn poll_for<T>(
    since: u64,
    spin_ns: u64,
    sleep_ns: u64,
    what: &str,
    mut poll: impl FnMut() -> Option<T>,
) -> Result<T, String> {
    loop {
        if let Some(v) = poll() {
            return Ok(v);
        }
        let waited = monotonic_ns().saturating_sub(since);
        if waited > PEER_TIMEOUT_NS {
            return Err(format!(
                "no {what} for {} s",
                PEER_TIMEOUT_NS / 1_000_000_000
            ));
        }
        if waited >= spin_ns {
            sleep_ns_rel(sleep_ns);
        } else {
            std::hint::spin_loop();
        }
    }
}

/// The pong child; killed if the ping side leaves early.
struct PongProcess(Child);

impl Drop for PongProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn ping(cli: &Cli) -> Result<(), String> {
    let axis = format!("pingpong-{}", std::process::id());
    let err = |e: ipc_types::IpcError| e.to_string();
    services::cleanup_and_count_alive("");
    let node = services::node("ipc-pingpong.ping").map_err(err)?;
    let tx = command_tx(&node, &axis, cli.command_via)?;
    let encoder = AxisPorts::new(&node, &axis)
        .encoder()
        .subscriber()
        .map_err(err)?;
    let mut pong = spawn_pong(cli, &axis)?;
    // After the spawn, so that the child does not inherit the ping side's core and priority.
    realtime(cli.ping_cpu, cli.ping_priority);
    let (mut rtt_ns, elapsed_s) = round_trips(cli, &tx, &encoder)?;
    let status = pong.0.wait().map_err(|e| format!("pong side: {e}"))?;
    if !status.success() {
        return Err(format!("the pong side failed ({status})"));
    }
    report(cli, &mut rtt_ns, elapsed_s);
    Ok(())
}

/// The ping side's end of the command channel, over `via`.
fn command_tx(node: &Node<ipc::Service>, axis: &str, via: Via) -> Result<CommandTx, String> {
    let err = |e: ipc_types::IpcError| e.to_string();
    Ok(match via {
        Via::Blackboard => {
            CommandTx::Board(AxisPorts::new(node, axis).command().writer().map_err(err)?)
        }
        Via::Pubsub => CommandTx::Pub(
            AxisPorts::new(node, axis)
                .stream::<ActuatorCommand>(Topic::Command)
                .publisher()
                .map_err(err)?,
        ),
    })
}

/// Starts this executable as the pong side on `axis`, for every round trip of `cli`.
fn spawn_pong(cli: &Cli, axis: &str) -> Result<PongProcess, String> {
    let total = cli.warm_up + cli.round_trips;
    let exe = std::env::current_exe().map_err(|e| format!("own executable: {e}"))?;
    let mut pong = Command::new(exe);
    pong.args(["--pong-axis", axis])
        .args(["--round-trips", &total.to_string(), "--warm-up", "0"])
        .args(["--command-via", cli.command_via.name()])
        .args(["--pong-spin-us", &cli.pong_spin_us.to_string()])
        .args(["--pong-sleep-us", &cli.pong_sleep_us.to_string()]);
    if let Some(c) = cli.pong_cpu {
        pong.args(["--pong-cpu", &c.to_string()]);
    }
    if let Some(p) = cli.pong_priority {
        pong.args(["--pong-priority", &p.to_string()]);
    }
    Ok(PongProcess(
        pong.spawn()
            .map_err(|e| format!("cannot start the pong side: {e}"))?,
    ))
}

/// Waits for the pong side, then runs the warm-up and the measured round trips: the measured
/// round-trip times, ns, and how long the measured ones took, s.
fn round_trips(
    cli: &Cli,
    tx: &CommandTx,
    encoder: &Subscriber<ipc::Service, EncoderSample, ()>,
) -> Result<(Vec<u64>, f64), String> {
    let total = cli.warm_up + cli.round_trips;
    let spin = cli.ping_spin_us * 1000;
    let sleep = cli.ping_sleep_us * 1000;
    // Sample 0 says the pong side is up (allow it 2 s to start).
    poll_for(
        monotonic_ns(),
        0,
        1_000_000,
        "first sample from the pong side",
        || newest(encoder).filter(|s| s.cycle == 0),
    )?;
    let mut rtt_ns = Vec::with_capacity(cli.round_trips);
    let mut started = monotonic_ns();
    for k in 0..total as u64 {
        if k == cli.warm_up as u64 {
            started = monotonic_ns();
        }
        let t0 = monotonic_ns();
        tx.send(ActuatorCommand {
            cycle: k,
            timestamp_ns: t0,
            force_n: 0.0,
            flags: ipc_types::command_flags::ENABLED,
            reserved: 0,
        })?;
        poll_for(t0, spin, sleep, "answer from the pong side", || {
            // The answer to command k is sample k + 1, as the plant answers the daemon.
            newest(encoder).filter(|s| s.cycle == k + 1)
        })?;
        let t1 = monotonic_ns();
        if k >= cli.warm_up as u64 {
            rtt_ns.push(t1 - t0);
        }
    }
    let elapsed_s = (monotonic_ns() - started) as f64 / 1e9;
    Ok((rtt_ns, elapsed_s))
}

fn pong(cli: &Cli, axis: &str) -> Result<(), String> {
    realtime(cli.pong_cpu, cli.pong_priority);
    let err = |e: ipc_types::IpcError| e.to_string();
    let node = services::node("ipc-pingpong.pong").map_err(err)?;
    let encoder = AxisPorts::new(&node, axis)
        .encoder()
        .publisher()
        .map_err(err)?;
    let rx = match cli.command_via {
        // The ping side created the blackboard before starting us.
        Via::Blackboard => CommandRx::Board(
            AxisPorts::new(&node, axis)
                .command()
                .reader()
                .map_err(err)?
                .ok_or("the command blackboard does not exist")?,
        ),
        // The stack's subscribers of its streams have a buffer of 8.
        Via::Pubsub => CommandRx::Sub(
            AxisPorts::new(&node, axis)
                .stream::<ActuatorCommand>(Topic::Command)
                .subscriber_with_buffer(8)
                .map_err(err)?,
        ),
    };
    let spin = cli.pong_spin_us * 1000;
    let sleep = cli.pong_sleep_us * 1000;
    let publish = |cycle: u64, applied_force_n: f64| -> Result<u64, String> {
        let sample = EncoderSample {
            cycle,
            timestamp_ns: monotonic_ns(),
            position_m: 0.0,
            applied_force_n,
            flags: 0,
            reserved: 0,
        };
        encoder
            .send_copy(sample)
            .map_err(|e| format!("sample send: {e:?}"))?;
        Ok(monotonic_ns())
    };
    let mut published_at = publish(0, 0.0)?;
    for k in 0..cli.round_trips as u64 {
        let cmd = poll_for(
            published_at,
            spin,
            sleep,
            "command from the ping side",
            || rx.newest().filter(|c| c.cycle == k),
        )?;
        published_at = publish(k + 1, cmd.force_n)?;
    }
    Ok(())
}

/// Prints the percentiles of the round trips.
fn report(cli: &Cli, rtt_ns: &mut [u64], elapsed_s: f64) {
    rtt_ns.sort_unstable();
    let n = rtt_ns.len();
    let us = |ns: u64| ns as f64 / 1e3;
    // The value at rank ceil(p·n), as the daemon's histograms take it.
    let pct = |p: f64| us(rtt_ns[((p * n as f64).ceil() as usize).clamp(1, n) - 1]);
    let mean = rtt_ns.iter().map(|&x| x as f64).sum::<f64>() / n.max(1) as f64 / 1e3;
    let via = cli.command_via.name();
    if n == 0 {
        println!("ipc-pingpong: no round trips measured");
        return;
    }
    if cli.json {
        let v = serde_json::json!({
            "round_trips": n, "warm_up": cli.warm_up, "command_via": via, "elapsed_s": elapsed_s,
            "min_us": us(rtt_ns[0]), "mean_us": mean, "p50_us": pct(0.5), "p99_us": pct(0.99),
            "p999_us": pct(0.999), "max_us": us(rtt_ns[n - 1]),
        });
        println!("{v}");
    } else {
        println!(
            "ipc-pingpong: {n} round trips (command via {via}, sample via pub/sub): p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.2} µs, mean {mean:.2} µs, {elapsed_s:.2} s",
            pct(0.5),
            pct(0.99),
            pct(0.999),
            us(rtt_ns[n - 1])
        );
    }
}

/// Pins the calling process, raises it to SCHED_FIFO, locks its memory and sets a 1 ns timer
/// slack, as the stack's processes do; a refusal is one line on stderr.
fn realtime(cpu: Option<usize>, priority: Option<i32>) {
    // SAFETY: prctl and mlockall with integer arguments.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong);
        libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE);
    }
    if let Some(cpu) = cpu {
        // SAFETY: a zeroed cpu_set_t with one bit set, passed by pointer with its size.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            let e = std::io::Error::last_os_error();
            eprintln!("ipc-pingpong: pinning to core {cpu} refused: {e}");
        }
    }
    if let Some(p) = priority {
        let param = libc::sched_param { sched_priority: p };
        // SAFETY: plain syscall on this process with a valid parameter.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            let e = std::io::Error::last_os_error();
            eprintln!("ipc-pingpong: SCHED_FIFO {p} refused: {e}; running without it");
        }
    }
}

/// Sleeps `ns` on CLOCK_MONOTONIC.
fn sleep_ns_rel(ns: u64) {
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a relative sleep with a valid timespec; an interruption just ends it early.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, 0, &ts, std::ptr::null_mut()) };
}
