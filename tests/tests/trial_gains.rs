//! Tuning a user can leave running (issue 14): a tuning session's gains are trials under a
//! lease, withdrawn at a cycle boundary when the tuner dies or the guard trips; committed
//! gains persist across a daemon restart; a bad state file costs the config's gains and a
//! warning, never the start.

use std::time::{Duration, Instant};

use ipc_types::trace_flags;
use servo_tests::*;

/// The tuner's lease (`tuner-client`'s `lease::LEASE_MS`) and how often it renews it.
const LEASE_NS: u64 = 1_000_000_000;
const RENEW_NS: u64 = LEASE_NS / 4;
const PERIOD_NS: u64 = 200_000;

#[test]
fn kill9_of_the_tuner_mid_experiment_brings_the_committed_gains_back_within_the_lease() {
    let _rt = realtime_turn();
    let axis = axis("trial-kill");
    let stack = wafer_stack(&axis, RT, false);
    let trace = record_trace(&axis);
    let mut tune = Proc::start(
        "tuner-client",
        &["--axis", &axis, "tune", "--iterations", "5"],
        stack.dir.join("tune.log"),
    );
    let t0 = Instant::now();
    while gains_json(&axis)["trial"] != true {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "no trial: {}",
            tune.log_text()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Mid-experiment: the pre-roll is 0.5 s, the move 0.3 s.
    std::thread::sleep(Duration::from_millis(400));
    let trial_version = gains_json(&axis)["version"].as_u64().unwrap();
    tune.kill9();
    let killed_ns = servo_rt::now_ns();
    std::thread::sleep(Duration::from_millis(1500));
    let samples = trace.finish();

    let i = samples
        .iter()
        .position(|s| s.flags & trace_flags::REVERTED != 0)
        .expect("a withdrawal in the trace");
    let (before, rev) = (&samples[i - 1], &samples[i]);
    assert_eq!(before.gains_version, trial_version);
    assert_ne!(before.flags & trace_flags::TRIAL, 0);
    assert_eq!((rev.gains_version, rev.flags & trace_flags::TRIAL), (0, 0));
    assert!(samples[i..].iter().all(|s| s.gains_version == 0));
    // The lease was last renewed less than a renewal period before the kill, so it ran out
    // between a lease less that period and a lease after it; the loop withdrew it at the
    // first cycle after (a host stall between the two records is counted, not failed).
    let after = rev
        .timestamp_ns
        .checked_sub(killed_ns)
        .expect("withdrawn after the kill");
    let stall = (rev.timestamp_ns - before.timestamp_ns).saturating_sub(PERIOD_NS);
    eprintln!(
        "withdrawn {:.1} ms after the kill, at cycle {}; stall before it {} µs",
        after as f64 / 1e6,
        rev.cycle,
        stall / 1000
    );
    assert!(
        after >= LEASE_NS - RENEW_NS,
        "withdrawn {after} ns after the kill: early"
    );
    assert!(
        after <= LEASE_NS + PERIOD_NS + stall + 1_000_000,
        "withdrawn {after} ns after the kill: later than the lease plus a cycle"
    );
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(
        (
            st["state"].as_str(),
            st["last_revert"].as_str(),
            st["gains_trial"].as_bool()
        ),
        (Some("enabled"), Some("lease lapsed"), Some(false)),
        "{st}"
    );
    let g = gains_json(&axis);
    assert_eq!(
        (g["kappa"].as_f64(), g["eps"].as_f64()),
        (Some(40.0), Some(0.02))
    );
    assert!(
        stack
            .daemon
            .log_text()
            .contains("trial gains or excitation withdrawn at cycle")
    );
    stack.stop(&axis);
}

/// Starts a daemon of the stack again on the same config and `args`.
fn restart_daemon(stack: &mut Stack, axis: &str, args: &[&str], log: &str) {
    command_ok(axis, &["shutdown"]);
    assert_eq!(stack.daemon.wait(Duration::from_secs(10)), Some(0));
    let cfg = stack.dir.join("servo.toml");
    let mut a = vec!["--config", cfg.to_str().unwrap()];
    a.extend_from_slice(args);
    stack.daemon = Proc::start("servo-daemon", &a, stack.dir.join(log));
    status(axis, Duration::from_secs(10));
}

#[test]
fn committed_gains_survive_a_restart_and_a_corrupt_state_file_falls_back_to_the_config() {
    let _rt = realtime_turn();
    let axis = axis("trial-persist");
    let state = scratch(&axis).join("state");
    std::fs::create_dir_all(&state).unwrap();
    let args = ["--state-dir", state.to_str().unwrap()];
    let mut stack = Stack::start(
        &axis,
        &ismc_daemon_config(&axis, RT, 250),
        &braked(wafer_plant_config(&axis, 100, "")),
        &args,
    );
    command_ok(&axis, &["gains", "set", "--kappa", "50", "--eps", "0.025"]);
    command_ok(&axis, &["gains", "set", "--kappa", "60", "--eps", "0.02"]);
    // A trial is not a commit: it neither survives a restart nor enters the history.
    command_ok(
        &axis,
        &[
            "gains",
            "try",
            "--kappa",
            "70",
            "--eps",
            "0.02",
            "--lease-ms",
            "10000",
        ],
    );

    restart_daemon(&mut stack, &axis, &args, "servo.2.log");
    let g = gains_json(&axis);
    assert_eq!(
        (
            g["kappa"].as_f64(),
            g["eps"].as_f64(),
            g["version"].as_u64(),
            g["trial"].as_bool()
        ),
        (Some(60.0), Some(0.02), Some(2), Some(false)),
        "{g}"
    );
    assert!(
        stack.daemon.log_text().contains("committed gains from"),
        "{}",
        stack.daemon.log_text()
    );
    let msg = command_ok(&axis, &["gains", "rollback"]);
    assert!(msg.contains("committed v3"), "{msg}");
    let (ok, text) = tuner(&axis, &["gains", "history", "--json"]);
    assert!(ok, "{text}");
    let h: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    let rows: Vec<(u64, f64, String)> = h["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e["version"].as_u64().unwrap(),
                e["kappa"].as_f64().unwrap(),
                e["tool"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert_eq!(
        rows,
        [
            (1, 50.0, "tuner-client gains set".to_string()),
            (2, 60.0, "tuner-client gains set".to_string()),
            (3, 50.0, "tuner-client gains rollback to v1".to_string()),
        ]
    );

    let file = state.join(format!("{axis}.gains.json"));
    std::fs::write(&file, "{\"format\": 1, \"axis\": ").unwrap();
    restart_daemon(&mut stack, &axis, &args, "servo.3.log");
    let g = gains_json(&axis);
    assert_eq!(
        (
            g["kappa"].as_f64(),
            g["eps"].as_f64(),
            g["version"].as_u64()
        ),
        (Some(40.0), Some(0.02), Some(0))
    );
    let log = stack.daemon.log_text();
    let line = log
        .lines()
        .find(|l| l.contains("not used"))
        .unwrap_or_else(|| panic!("no warning: {log}"));
    assert!(
        line.contains("WARN") && line.contains("corrupt") && line.contains("config's gains"),
        "{line}"
    );
    let aside: Vec<_> = std::fs::read_dir(&state)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".rejected-"))
        .collect();
    assert_eq!(aside.len(), 1, "the bad file is kept aside");
    assert_eq!(
        std::fs::read_to_string(aside[0].path()).unwrap(),
        "{\"format\": 1, \"axis\": "
    );
    stack.stop(&axis);
}

#[test]
fn gains_far_past_the_boundary_layer_limit_are_withdrawn_by_the_guard_and_the_axis_stays_enabled() {
    let _rt = realtime_turn();
    let axis = axis("trial-guard");
    let stack = wafer_stack(&axis, RT, false);
    let trace = record_trace(&axis);
    let msg = command_ok(
        &axis,
        &[
            "gains",
            "try",
            "--kappa",
            "500",
            "--eps",
            "0.001",
            "--past-stability-limit",
            "--lease-ms",
            "10000",
        ],
    );
    assert!(msg.contains("trial v1"), "{msg}");
    let st = wait_status(&axis, Duration::from_secs(10), "the guard", |s| {
        s["reverts"] == 1
    });
    let samples = trace.finish();
    assert_eq!(
        (
            st["state"].as_str(),
            st["last_revert"].as_str(),
            st["gains_version"].as_u64(),
            st["fault_active"].as_bool()
        ),
        (
            Some("enabled"),
            Some("guard: chatter"),
            Some(0),
            Some(false)
        ),
        "{st}"
    );
    let trial: Vec<_> = samples.iter().filter(|s| s.gains_version == 1).collect();
    let rev = samples
        .iter()
        .find(|s| s.flags & trace_flags::REVERTED != 0)
        .expect("the withdrawal in the trace");
    let last = trial.last().expect("trial cycles");
    // Withdrawn at the next cycle boundary: the next cycle the loop saw (the ones a host
    // stall hid from it are stepped through on the committed gains, flagged MISSED).
    let hidden: Vec<_> = samples
        .iter()
        .filter(|s| s.cycle > last.cycle && s.cycle < rev.cycle)
        .collect();
    assert!(
        hidden.iter().all(|s| s.flags & trace_flags::MISSED != 0),
        "{hidden:?}"
    );
    assert_eq!(rev.cycle - last.cycle - 1, hidden.len() as u64);
    // Before the daemon's own limits: the trial's largest command stayed inside them.
    let max_u = trial.iter().map(|s| s.u_n.abs()).fold(0.0, f64::max);
    eprintln!(
        "the guard withdrew the trial after {} cycles; largest command {max_u:.0} N",
        trial.len()
    );
    assert!(trial.len() < 50, "{} cycles of chatter", trial.len());
    assert!(max_u < 5000.0);
    assert!(stack.daemon.log_text().contains("guard: chatter"));
    stack.stop(&axis);
}
