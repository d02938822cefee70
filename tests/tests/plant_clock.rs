//! The plant owns the clock: the shipped configs run for a minute each with the daemon
//! following the plant's samples (no fault but after a counted stall of the loop; every late
//! command counted; the delay of each cycle in the trace), and a daemon stopped mid-move
//! leaves a plant that keeps its clock.

use std::time::{Duration, Instant};

use ipc_types::{ServoState, TraceSample, encoder_flags, trace_flags};
use servo_tests::*;

/// A shipped config, for `axis`.
fn shipped(name: &str, axis: &str) -> String {
    let text = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/config")
            .join(name),
    )
    .expect("shipped config");
    let line = text
        .lines()
        .find(|l| l.starts_with("axis = "))
        .expect("axis");
    text.replace(line, &format!("axis = \"{axis}\""))
}

/// The longest run of consecutive cycles whose command did not reach the plant in its
/// period (missed by the loop, held on a bad or missing sample, or late) among `samples` in the `window` cycles before `at`.
fn longest_stall(samples: &[TraceSample], at: u64, window: u64, period_ns: u32) -> u64 {
    let (mut run, mut longest, mut last) = (0, 0, None);
    for s in samples
        .iter()
        .filter(|s| s.cycle + window >= at && s.cycle <= at)
    {
        let held = s.flags & (trace_flags::MISSED | trace_flags::BAD_SAMPLE) != 0
            || s.command_delay_ns > period_ns;
        let next = last.is_none_or(|c: u64| s.cycle == c + 1);
        run = if held && next {
            run + 1
        } else {
            u64::from(held)
        };
        longest = longest.max(run);
        last = Some(s.cycle);
    }
    longest
}

/// Moves back and forth for `secs`, then checks the run against its trace. A fault is
/// reset and the run goes on, as an operator would; each must follow a stall of the loop
/// that the trace counts (the plant, on its own clock, felt the held command through it).
fn minute_run(name: &str, servo: &str, plant: &str, target_m: f64, secs: u64) {
    let _rt = realtime_turn();
    let axis = axis(name);
    let trace = record_trace(&axis);
    let stack = Stack::start(&axis, &shipped(servo, &axis), &shipped(plant, &axis), &[]);
    command_ok(&axis, &["enable"]);
    let t0 = Instant::now();
    let mut to = target_m;
    let mut faults = Vec::new();
    let mut st;
    loop {
        st = status(&axis, Duration::from_secs(5));
        if st["state"] == "faulted" {
            faults.push((
                st["fault_cycle"].as_u64().unwrap(),
                st["fault_detail"].clone(),
            ));
            command_ok(&axis, &["reset"]);
            command_ok(&axis, &["enable"]);
        }
        if t0.elapsed() >= Duration::from_secs(secs) {
            break;
        }
        // A refused move (the last one still running) is fine: the next one goes.
        let _ = tuner(&axis, &["move", "--to", &to.to_string()]);
        to = if to == 0.0 { target_m } else { 0.0 };
        std::thread::sleep(Duration::from_secs(2));
    }
    let samples = trace.finish();
    stack.stop(&axis);

    assert_eq!(st["clock"], "plant", "{st}");
    let rate_hz = st["rate_hz"].as_f64().unwrap();
    let period_ns = (1e9 / rate_hz).round() as u32;
    // A stall of at least 1 ms in the 50 ms before the fault.
    let (stall, window) = ((rate_hz / 1000.0) as u64, (rate_hz / 20.0) as u64);
    for (at, detail) in &faults {
        let longest = longest_stall(&samples, *at, window, period_ns);
        assert!(
            longest >= stall,
            "fault {detail} at cycle {at} with no stall before it (longest run of held commands: {longest} cycles)"
        );
        eprintln!(
            "{name}: fault {detail} at cycle {at}, after {longest} cycles of held commands (a counted stall); reset"
        );
    }
    let enabled: Vec<_> = samples
        .iter()
        .filter(|s| s.state == ServoState::Enabled as u32 && s.y_m.is_finite())
        .collect();
    assert!(
        enabled.len() as u64 > secs * 1000,
        "{} samples",
        enabled.len()
    );
    // The delay of each cycle that answered a sample is in its trace sample (a cycle the
    // loop missed sent no command).
    let answered: Vec<_> = enabled
        .iter()
        .filter(|s| s.flags & trace_flags::MISSED == 0)
        .collect();
    let with_delay = answered.iter().filter(|s| s.command_delay_ns > 0).count();
    assert!(
        with_delay as f64 > 0.99 * answered.len() as f64,
        "{with_delay} of {} cycles show their delay",
        answered.len()
    );
    // Every late command is counted: the trace's, and at most those of the cycles the trace
    // lost, up to the cycle of the status (the trace runs on after it).
    let upto: Vec<_> = samples
        .iter()
        .filter(|s| s.cycle <= st["cycle"].as_u64().unwrap())
        .collect();
    let traced_late = upto
        .iter()
        .filter(|s| s.command_delay_ns > period_ns)
        .count() as u64;
    let gaps: u64 = upto
        .windows(2)
        .map(|w| w[1].cycle.saturating_sub(w[0].cycle + 1))
        .sum();
    let late = st["late_commands"].as_u64().unwrap();
    assert!(
        traced_late <= late && late <= traced_late + gaps,
        "status counts {late} late commands, the trace shows {traced_late} (gaps {gaps})"
    );
    let cycles = st["cycles"].as_u64().unwrap();
    let d = &st["command_delay"];
    let w = &st["latency"];
    eprintln!(
        "{name}: {} faults after stalls, {cycles} cycles, missed samples {} ({:.3}%), late commands {late} ({:.0} per million), \
         command delay p50 {} p99 {} p99.9 {} max {} µs, wake-up p50 {} p99 {} p99.9 {} µs",
        faults.len(),
        st["missed_samples"],
        st["missed_samples"].as_f64().unwrap() * 100.0 / cycles as f64,
        late as f64 * 1e6 / cycles as f64,
        d["p50_us"],
        d["p99_us"],
        d["p999_us"],
        d["max_us"],
        w["p50_us"],
        w["p99_us"],
        w["p999_us"],
    );
}

#[test]
fn shipped_ismc_at_5khz_follows_the_plant_for_a_minute_without_a_fault() {
    minute_run(
        "minute-ismc",
        "wafer-ismc.servo.toml",
        "wafer.plant.toml",
        0.2,
        60,
    );
}

#[test]
fn shipped_pfvsta_at_10khz_follows_the_plant_for_a_minute_without_a_fault() {
    minute_run(
        "minute-pfvsta",
        "linear-pfvsta.servo.toml",
        "linear.plant.toml",
        0.05,
        60,
    );
}

fn signal(pid: u32, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([&format!("-{sig}"), &pid.to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill -{sig} {pid}");
}

#[test]
fn a_daemon_stopped_mid_move_leaves_a_plant_that_keeps_its_clock() {
    let _rt = realtime_turn();
    let axis = axis("sigstop");
    let timeout_cycles = 50; // 10 ms: shorter than the stop
    let enc = record_encoder(&axis);
    let stack = Stack::start(
        &axis,
        &ismc_daemon_config(&axis, RT, 250),
        &wafer_plant_config(&axis, timeout_cycles, ""),
        &[],
    );
    command_ok(&axis, &["enable"]);
    command_ok(&axis, &["move", "--to", "0.05", "--profile", "slow"]);
    std::thread::sleep(Duration::from_millis(300));
    signal(stack.daemon.pid(), "STOP");
    std::thread::sleep(Duration::from_millis(20));
    signal(stack.daemon.pid(), "CONT");
    std::thread::sleep(Duration::from_millis(300));
    let st = status(&axis, Duration::from_secs(5));
    let samples = enc.finish();
    stack.stop(&axis);

    // Nothing in the plant waited: every sample it published is stamped on its own grid.
    let c0 = samples[0].cycle;
    for w in samples.windows(2) {
        assert!(
            on_the_plants_grid(&w[0], &w[1], 200_000),
            "cycle {} is off the plant's grid: {:?}",
            w[1].cycle,
            w
        );
    }
    // The stage felt the held force for the timeout, then the safe force, then commands again.
    let lost = samples
        .iter()
        .position(|s| s.flags & encoder_flags::NO_COMMAND != 0 && s.cycle > c0 + 1000)
        .expect("the plant went to its safe input while the daemon was stopped");
    let held = samples[lost - 1].applied_force_n;
    assert_ne!(held, 0.0);
    let held_from = samples[..lost]
        .iter()
        .rposition(|s| s.applied_force_n != held)
        .expect("forces changed during the move")
        + 1;
    let held_periods = periods_between(&samples, held_from, lost);
    assert!(
        held_periods.contains(&(timeout_cycles + 1)),
        "the held force lasted the timeout, not {held_periods:?} periods"
    );
    assert_eq!(samples[lost].applied_force_n, 0.0);
    let resumed = samples[lost..]
        .iter()
        .position(|s| s.flags & encoder_flags::NO_COMMAND == 0)
        .expect("commands again after SIGCONT");
    assert!(resumed > 0);
    // 20 ms is inside the daemon's 50 ms watchdog: it counted the gap and carried on.
    assert_eq!(st["state"], "enabled", "{st}");
    assert!(st["missed_samples"].as_u64().unwrap() >= 50, "{st}");
}

#[test]
fn a_stall_of_the_whole_host_is_not_a_lost_daemon() {
    let _rt = realtime_turn();
    let axis = axis("hoststall");
    let stack = Stack::start(
        &axis,
        &ismc_daemon_config(&axis, RT, 250),
        &wafer_plant_config(&axis, 100, ""),
        &[],
    );
    command_ok(&axis, &["enable"]);
    command_ok(&axis, &["move", "--to", "0.05", "--profile", "slow"]);
    std::thread::sleep(Duration::from_millis(300));
    // Both processes stop for 40 ms, twice the plant's command timeout, as both do when
    // this VM stalls; the plant wakes first and finds no new command.
    for _ in 0..3 {
        signal(stack.daemon.pid(), "STOP");
        signal(stack.plant.pid(), "STOP");
        std::thread::sleep(Duration::from_millis(40));
        signal(stack.plant.pid(), "CONT");
        signal(stack.daemon.pid(), "CONT");
        std::thread::sleep(Duration::from_millis(300));
    }
    let st = status(&axis, Duration::from_secs(5));
    let plant_log = stack.plant.log_text();
    stack.stop(&axis);
    // The daemon was paused with the plant: the plant kept its channel, and the loop ran on.
    assert!(
        !plant_log.contains("looking for its command channel again"),
        "{plant_log}"
    );
    assert_eq!(st["state"], "enabled", "{st}");
}
