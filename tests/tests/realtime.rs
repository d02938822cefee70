//! Realtime clock: 5 s runs at 5 kHz (ISMC) and 10 kHz (PFVSTA) complete and report their
//! latency statistics and overruns (reported, not asserted: this VM stalls for milliseconds
//! now and then); the loop allocates nothing and makes no syscall but its clock.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use servo_tests::*;

fn report(name: &str, s: &serde_json::Value) {
    let l = &s["latency"];
    let c = &s["compute"];
    eprintln!(
        "{name}: {} cycles, wake-up p50 {} p99 {} p99.9 {} max {} µs, compute p99 {} µs, overruns {}, missed {}, rt {}",
        s["cycles"],
        l["p50_us"],
        l["p99_us"],
        l["p999_us"],
        l["max_us"],
        c["p99_us"],
        s["overruns"],
        s["missed_samples"],
        s["realtime_ok"]
    );
}

fn five_second_run(
    axis: &str,
    daemon_cfg: String,
    plant_cfg: String,
    rate_hz: f64,
    target_m: f64,
) -> serde_json::Value {
    let stack = Stack::start(axis, &daemon_cfg, &plant_cfg, &[]);
    let t0 = Instant::now();
    command_ok(axis, &["enable"]);
    command_ok(axis, &["move", "--to", &target_m.to_string()]);
    std::thread::sleep(Duration::from_millis(2500).saturating_sub(t0.elapsed()));
    command_ok(axis, &["move", "--to", "0"]);
    std::thread::sleep(Duration::from_secs(5).saturating_sub(t0.elapsed()));
    let st = status(axis, Duration::from_secs(5));
    stack.stop(axis);
    assert_eq!(st["state"], "enabled", "{st}");
    assert_eq!(st["rate_hz"], rate_hz);
    let cycles = st["cycles"].as_u64().unwrap();
    assert!(
        cycles as f64 > 0.8 * 4.5 * rate_hz,
        "only {cycles} cycles in 5 s"
    );
    let l = &st["latency"];
    assert!(
        l["count"].as_u64().unwrap() > 1000 && l["p99_us"].as_f64().unwrap() > 0.0,
        "{st}"
    );
    for key in ["overruns", "missed_samples", "late_samples"] {
        assert!(st[key].is_u64(), "{key} is reported");
    }
    assert_eq!(
        st["loop_allocations"], 0,
        "the loop allocated over {cycles} cycles"
    );
    st
}

#[test]
fn realtime_5khz_ismc_run_completes_and_reports_latency() {
    let _rt = realtime_turn();
    let axis = axis("rt-ismc");
    let st = five_second_run(
        &axis,
        // 250 cycles = 50 ms: this VM stalls for up to ≈ 20 ms; a stall is an overrun, not a fault.
        ismc_daemon_config(&axis, RT, 250),
        wafer_plant_config(&axis, 100, ""),
        5000.0,
        0.2,
    );
    report("ISMC 5 kHz", &st);
    assert!(
        st["error_m"].as_f64().unwrap().abs() < 1e-4,
        "settled back at 0: {st}"
    );
}

#[test]
fn realtime_10khz_pfvsta_run_completes_and_reports_latency() {
    let _rt = realtime_turn();
    let axis = axis("rt-pfvsta");
    let st = five_second_run(
        &axis,
        // 500 cycles = 50 ms, as at 5 kHz.
        pfvsta_daemon_config(&axis, RT, 500),
        linear_plant_config(&axis, 200),
        10_000.0,
        0.05,
    );
    report("PFVSTA 10 kHz", &st);
    assert!(
        st["error_m"].as_f64().unwrap().abs() < 1e-4,
        "settled back at 0: {st}"
    );
}

/// The loop thread's id, from /proc (the thread is named `servo-loop`).
fn loop_tid(pid: u32) -> u32 {
    for e in std::fs::read_dir(format!("/proc/{pid}/task"))
        .expect("/proc")
        .flatten()
    {
        let comm = std::fs::read_to_string(e.path().join("comm")).unwrap_or_default();
        if comm.trim() == "servo-loop" {
            return e.file_name().to_string_lossy().parse().unwrap();
        }
    }
    panic!("no servo-loop thread in {pid}");
}

/// The clock (and the kernel's restart of the sleep strace interrupted on attach).
const CLOCK_SYSCALLS: [&str; 2] = ["clock_nanosleep", "restart_syscall"];

#[test]
fn loop_thread_following_the_plant_makes_only_clock_and_ipc_syscalls() {
    loop_thread_makes_only_clock_and_ipc_syscalls("plant", "poll", &CLOCK_SYSCALLS);
}

#[test]
fn loop_thread_waking_on_the_plant_event_makes_only_clock_and_ipc_syscalls() {
    // iceoryx2's event is a unix datagram socket: a receive with its timeout set per wait.
    let event = ["recvfrom", "setsockopt", "fcntl", "restart_syscall"];
    loop_thread_makes_only_clock_and_ipc_syscalls("plant", "event", &event);
}

#[test]
fn loop_thread_on_its_own_timer_makes_only_clock_and_ipc_syscalls() {
    loop_thread_makes_only_clock_and_ipc_syscalls("timer", "poll", &CLOCK_SYSCALLS);
}

/// Straces the loop of a daemon on `clock` (waking with `wake` when it follows the plant):
/// every syscall is one of `allowed`, and the first of them (the wait) ran every cycle.
fn loop_thread_makes_only_clock_and_ipc_syscalls(clock: &str, wake: &str, allowed: &[&str]) {
    let _rt = realtime_turn();
    let strace = std::process::Command::new("strace").arg("-V").output();
    assert!(
        strace.is_ok(),
        "strace is needed (apt-get install -y strace; .ci/run installs it)"
    );
    let axis = axis(&format!("syscalls-{clock}-{wake}"));
    // strace stops the loop at every syscall, and this VM can leave strace off the CPU for
    // tens of ms: the watchdogs here allow half a second, so the slowdown the test injects
    // is counted (missed samples) rather than tripping the fault it would on a stage.
    let tolerant = 2500;
    let stack = Stack::start(
        &axis,
        &ismc_daemon_config(&axis, &format!("wake = \"{wake}\""), tolerant),
        // Braked until enabled: unbraked, the −20 N force slides the stage for as long as
        // the start-up takes, and enabling on a sliding stage can pass the command limit.
        &braked(wafer_plant_config(&axis, u64::from(tolerant), "")),
        &["--clock", clock],
    );
    let (dir, daemon) = (&stack.dir, &stack.daemon);
    command_ok(&axis, &["enable"]);
    // Slowly, so a command held through a stall barely moves the stage.
    command_ok(&axis, &["move", "--to", "0.2", "--profile", "slow"]);
    let tid = loop_tid(daemon.pid());
    let out = dir.join("strace.txt");
    // Attach to the loop thread alone for one second of a move, then detach (SIGINT).
    let st = std::process::Command::new("timeout")
        .args([
            "-s",
            "INT",
            "1",
            "strace",
            "-qq",
            "-p",
            &tid.to_string(),
            "-o",
            out.to_str().unwrap(),
        ])
        .status()
        .expect("strace");
    assert!(st.code().is_some());
    let text = std::fs::read_to_string(&out).expect("strace output");
    let mut calls: BTreeMap<String, u64> = BTreeMap::new();
    for line in text.lines() {
        if let Some(name) = line.split('(').next() {
            if !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                *calls.entry(name.to_string()).or_default() += 1;
            }
        }
    }
    eprintln!("loop thread syscalls over 1 s ({clock} clock, wake {wake}): {calls:?}");
    assert!(
        calls.keys().all(|c| allowed.contains(&c.as_str())),
        "unexpected syscalls in the loop: {calls:?}"
    );
    assert!(
        calls.get(allowed[0]).copied().unwrap_or(0) > 200,
        "the loop waited with {} every cycle: {calls:?}",
        allowed[0]
    );
    let after = status(&axis, Duration::from_secs(5));
    eprintln!("missed samples under strace: {}", after["missed_samples"]);
    assert_eq!(after["clock"], clock, "the daemon ran the clock asked for");
    assert_eq!(after["state"], "enabled", "{after}");
}

#[test]
fn status_watch_prints_each_new_status_on_one_connection() {
    let _rt = realtime_turn();
    let axis = axis("watch");
    let _stack = wafer_stack(&axis, RT, false);
    let out = run(
        "tuner-client",
        &[
            "--axis", &axis, "status", "--watch", "--json", "--count", "3",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cycles: Vec<u64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let s: serde_json::Value = serde_json::from_str(l).expect("one JSON object a line");
            s["cycles"].as_u64().expect("cycles")
        })
        .collect();
    assert_eq!(cycles.len(), 3, "{cycles:?}");
    assert!(cycles.windows(2).all(|w| w[0] < w[1]), "{cycles:?}");
}
