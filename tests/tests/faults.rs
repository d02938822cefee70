//! States, faults and watchdogs, with the real processes: a dead or misbehaving plant faults
//! the daemon, a dead daemon sends the plant to zero force, and both recover.

use std::time::Duration;

use ipc_types::{
    PROTOCOL_VERSION, Refusal, RequestKind, ServoState, command_flags, encoder_flags, trace_flags,
};
use servo_tests::*;

const SECS: fn(u64) -> Duration = Duration::from_secs;

/// Emulator (with `plant_cfg`) and the ISMC daemon at SCHED_FIFO with `max_bad` cycles of
/// bad samples allowed.
fn start_pair(axis: &str, max_bad: u32, plant_cfg: String) -> Stack {
    Stack::start(
        axis,
        &ismc_daemon_config(axis, RT, max_bad),
        &plant_cfg,
        &[],
    )
}

#[test]
fn kill_emulator_faults_daemon_within_watchdog_and_reset_recovers() {
    let _rt = realtime_turn();
    let axis = axis("kill-plant");
    let max_bad = 250; // 50 ms: longer than this VM's stalls (≈ 20 ms seen)
    let rec = record_trace(&axis);
    let Stack {
        dir,
        mut plant,
        daemon: _daemon,
    } = start_pair(&axis, max_bad, wafer_plant_config(&axis, 250, ""));
    command_ok(&axis, &["enable"]);
    command_ok(&axis, &["move", "--to", "0.05", "--profile", "slow"]);
    std::thread::sleep(Duration::from_millis(300));
    plant.kill9();
    let st = wait_status(&axis, SECS(10), "the daemon to fault", |s| {
        s["state"] == "faulted"
    });
    assert_eq!(st["last_fault"], "missing encoder samples", "{st}");
    assert!(
        st["fault_detail"]
            .as_str()
            .unwrap()
            .contains("missing encoder samples at cycle"),
        "{st}"
    );
    let cmd = current_command(&axis).expect("command channel");
    assert_eq!(
        (cmd.force_n, cmd.flags),
        (0.0, command_flags::SAFE),
        "the safe command is output"
    );

    // The fault came after exactly max_bad_cycles + 1 cycles without a sample.
    let trace = rec.finish();
    let first_fault = trace
        .iter()
        .position(|t| t.state == ServoState::Faulted as u32)
        .expect("a faulted trace sample");
    let bad_run = trace[..=first_fault]
        .iter()
        .rev()
        .take_while(|t| t.flags & trace_flags::BAD_SAMPLE != 0)
        .count();
    assert_eq!(
        bad_run,
        max_bad as usize + 1,
        "cycles without a sample before the fault"
    );

    // Each refusal says why in a code a client acts on, besides the words: a reset, and
    // without a plant no enable.
    let refused = |kind, target_m| control_reply(&axis, kind, target_m);
    assert_eq!(refused(RequestKind::Enable, 0.0).0, Refusal::Faulted);
    let (why, msg) = refused(RequestKind::ResetFault, 0.0);
    assert_eq!(why, Refusal::None, "{msg}");
    assert!(msg.contains("fault reset"), "{msg}");
    assert_eq!(refused(RequestKind::ResetFault, 0.0).0, Refusal::NotFaulted);
    assert_eq!(refused(RequestKind::Move, 0.01).0, Refusal::NotEnabled);
    assert_eq!(refused(RequestKind::Move, 1e3).0, Refusal::Invalid);
    let (why, msg) = refused(RequestKind::Enable, 0.0);
    assert_eq!(why, Refusal::NoSample, "{msg}");

    // A restarted emulator brings it back.
    let pcfg = dir.join("plant.toml");
    let _plant2 = Proc::start(
        "plant-emulator",
        &["--config", pcfg.to_str().unwrap()],
        dir.join("plant2.log"),
    );
    command_ok(&axis, &["enable"]);
    let st = wait_status(&axis, SECS(5), "enabled again", |s| s["state"] == "enabled");
    assert_eq!(st["fault_active"], false);
}

#[test]
fn kill_daemon_sends_emulator_to_zero_force_and_a_new_daemon_starts_cleanly() {
    let _rt = realtime_turn();
    let axis = axis("kill-daemon");
    let timeout_cycles = 100;
    let rec = record_encoder(&axis);
    // Braked: the dead daemon's stage holds still (under −20 N it would otherwise drift past
    // the position limit before a new daemon, started seconds later on a loaded VM, enables).
    let Stack {
        dir,
        plant,
        mut daemon,
    } = start_pair(
        &axis,
        250,
        braked(wafer_plant_config(&axis, timeout_cycles, "")),
    );
    // The kill must find a daemon driving the move. A host stall longer than its 50 ms of
    // bad cycles faults it first, as it should: counted, and the move run again.
    for stalls in 0.. {
        command_ok(&axis, &["enable"]);
        command_ok(&axis, &["move", "--to", "0.05", "--profile", "slow"]);
        std::thread::sleep(Duration::from_millis(300));
        let st = status(&axis, SECS(5));
        if st["state"] == "enabled" {
            break;
        }
        eprintln!(
            "the daemon was {} before the kill ({}): counted, the move run again",
            st["state"], st["fault_detail"]
        );
        assert!(stalls < 2, "not driving before the kill three times: {st}");
        if st["state"] == "faulted" {
            command_ok(&axis, &["reset"]);
        }
    }
    daemon.kill9();
    std::thread::sleep(Duration::from_millis(300));
    let samples = rec.finish();
    let first_free = samples
        .iter()
        .position(|s| s.flags & encoder_flags::NO_COMMAND != 0 && s.cycle > 1000)
        .expect("zero-force samples after the kill");
    let (last, first) = (samples[first_free - 1], samples[first_free]);
    // The plant never waits: it latched every period on its own clock (an instant it could
    // not publish in time, in a stall of its own, is a gap on the same grid).
    assert!(first.cycle > last.cycle, "{last:?} {first:?}");
    assert!(
        on_the_plants_grid(&last, &first, 200_000),
        "{last:?} {first:?}"
    );
    assert!(
        samples[first_free..]
            .iter()
            .all(|s| s.applied_force_n == 0.0 && s.flags & encoder_flags::NO_COMMAND != 0)
    );
    // The brake holds the stage where the daemon left it (to within the 1 nm noise).
    let held = samples[first_free].position_m;
    assert!(
        samples[first_free..]
            .iter()
            .all(|s| (s.position_m - held).abs() < 1e-7),
        "the braked stage moved"
    );
    // Before that, the daemon's last force stayed applied for the timeout, as on a real
    // amplifier whose controller died.
    let held_from = samples[..first_free]
        .iter()
        .rposition(|s| s.applied_force_n != last.applied_force_n)
        .expect("forces changed during the move")
        + 1;
    let held_periods = periods_between(&samples, held_from, first_free);
    assert!(
        held_periods.contains(&(timeout_cycles + 1)),
        "the last force was held for {held_periods:?} periods"
    );
    assert!(plant.log_text().contains("safe input"));

    // A new daemon on the same axis starts cleanly and takes over.
    let dcfg = dir.join("servo.toml");
    let daemon2 = Proc::start(
        "servo-daemon",
        &["--config", dcfg.to_str().unwrap()],
        dir.join("servo2.log"),
    );
    command_ok(&axis, &["enable"]);
    wait_status(&axis, SECS(5), "the new daemon enabled", |s| {
        s["state"] == "enabled"
    });
    assert!(
        !daemon2.log_text().contains("ERROR"),
        "{}",
        daemon2.log_text()
    );
}

#[test]
fn second_daemon_for_an_axis_refuses_to_start() {
    let _rt = realtime_turn();
    let axis = axis("second");
    let stack = start_pair(&axis, 250, wafer_plant_config(&axis, 250, ""));
    let dir = &stack.dir;
    let out = run(
        "servo-daemon",
        &["--config", dir.join("servo.toml").to_str().unwrap()],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("already has a running servo-daemon"), "{err}");
    // The first one is unaffected.
    assert_eq!(status(&axis, SECS(5))["state"], "disabled");
}

#[test]
fn second_plant_for_an_axis_refuses_to_start_and_the_first_runs_on() {
    let _rt = realtime_turn();
    let axis = axis("second-plant");
    let stack = start_pair(&axis, 250, wafer_plant_config(&axis, 250, ""));
    command_ok(&axis, &["enable"]);
    let before = status(&axis, SECS(5));
    let mut second = Proc::start(
        "plant-emulator",
        &["--config", stack.dir.join("plant.toml").to_str().unwrap()],
        stack.dir.join("plant2.log"),
    );
    let code = second.wait(SECS(5));
    let err = second.log_text();
    second.kill9();
    assert_eq!(code, Some(1), "a second plant started: {err}");
    assert!(
        err.contains("already has a live publisher: another plant side"),
        "{err}"
    );
    std::thread::sleep(SECS(1));
    let after = status(&axis, SECS(5));
    assert_eq!(after["state"], "enabled", "{after}");
    assert_eq!(
        after["out_of_sequence"], before["out_of_sequence"],
        "the first plant's samples were interleaved with another's: {after}"
    );
    stack.stop(&axis);
}

#[test]
fn the_stage_gets_the_safe_force_while_disabled_and_while_faulted() {
    let _rt = realtime_turn();
    let axis = axis("safe-force");
    // +20 N against the stage's −20 N: a disabled stage without a brake stays at rest.
    let daemon = ismc_daemon_config(&axis, RT, 250) + "[safe]\ncommand_n = 20.0\n";
    let fault = "[[fault]]\nkind = \"nan\"\nfrom_cycle = 15000\ncycles = 500\n";
    let enc = record_encoder(&axis);
    let stack = Stack::start(&axis, &daemon, &wafer_plant_config(&axis, 250, fault), &[]);
    std::thread::sleep(SECS(1));
    let enabled_at = cycle_in(&command_ok(&axis, &["enable"]));
    let st = wait_status(&axis, SECS(15), "the daemon to fault", |s| {
        s["state"] == "faulted"
    });
    let faulted_at = st["fault_cycle"].as_u64().unwrap();
    std::thread::sleep(SECS(1));
    let samples = enc.finish();
    stack.stop(&axis);

    let first = samples
        .iter()
        .position(|s| s.flags & encoder_flags::NO_COMMAND == 0)
        .expect("the plant got commands");
    let after_first = &samples[first..];
    let no_command = after_first
        .iter()
        .filter(|s| s.flags & encoder_flags::NO_COMMAND != 0)
        .count();
    assert_eq!(no_command, 0, "the plant went without commands");
    // A sample reports the force in effect at its latch: that of the cycle before, or
    // older if the command came late.
    let in_window = |from: u64, to: u64| {
        after_first
            .iter()
            .filter(move |s| s.cycle >= from && s.cycle < to)
    };
    let disabled: Vec<_> = in_window(samples[first].cycle + 10, enabled_at).collect();
    let faulted: Vec<_> = in_window(faulted_at + 10, u64::MAX).collect();
    assert!(
        disabled.len() > 2000 && faulted.len() > 2000,
        "{} {}",
        disabled.len(),
        faulted.len()
    );
    for s in disabled.iter().chain(&faulted) {
        assert_eq!(
            s.applied_force_n, 20.0,
            "cycle {} (enabled at {enabled_at}, faulted at {faulted_at})",
            s.cycle
        );
    }
}

#[test]
fn a_stage_braked_mid_move_is_at_rest_when_the_brake_lets_go() {
    let _rt = realtime_turn();
    let axis = axis("brake");
    let stack = start_pair(&axis, 250, braked(wafer_plant_config(&axis, 250, "")));
    command_ok(&axis, &["enable"]);
    command_ok(&axis, &["move", "--to", "0.2"]);
    // Mid-move, near top speed (≈ 1 m/s): disable, and the brake takes the stage.
    std::thread::sleep(Duration::from_millis(150));
    command_ok(&axis, &["disable"]);
    std::thread::sleep(Duration::from_millis(1500));
    let braked_at = status(&axis, SECS(5))["position_m"].as_f64().unwrap();
    let trace = record_trace(&axis);
    command_ok(&axis, &["enable"]);
    std::thread::sleep(Duration::from_millis(500));
    let st = status(&axis, SECS(5));
    let samples = trace.finish();
    stack.stop(&axis);
    assert_eq!(st["state"], "enabled", "the stage lurched on release: {st}");
    let moved = samples
        .iter()
        .filter(|s| s.state == ServoState::Enabled as u32 && s.y_m.is_finite())
        .map(|s| (s.y_m - braked_at).abs())
        .fold(0.0, f64::max);
    // On release the −20 N the brake held meets a loop whose integrator starts from zero: a
    // transient of ≈ 20 µm. A stage that kept its velocity lurched 3.7 mm and faulted.
    assert!(
        moved < 1e-4,
        "the stage moved {moved} m after the brake let go (it was at rest at {braked_at} m)"
    );
}

fn injected_fault_faults_daemon(name: &str, kind: &str, cause: &str) {
    let axis = axis(name);
    // The fault starts 2 s after the emulator and lasts longer than the watchdog allows.
    let fault = format!("[[fault]]\nkind = \"{kind}\"\nfrom_cycle = 10000\ncycles = 500\n");
    let _stack = start_pair(&axis, 250, wafer_plant_config(&axis, 250, &fault));
    command_ok(&axis, &["enable"]);
    let st = wait_status(&axis, SECS(15), "the daemon to fault", |s| {
        s["state"] == "faulted"
    });
    assert_eq!(st["last_fault"], cause, "{st}");
    let at = st["fault_cycle"].as_u64().unwrap();
    assert!(
        (10_000..10_000 + 300).contains(&at),
        "faulted at cycle {at}"
    );
    assert_eq!(current_command(&axis).unwrap().force_n, 0.0);
}

#[test]
fn nan_sample_faults_daemon() {
    let _rt = realtime_turn();
    injected_fault_faults_daemon("nan", "nan", "non-finite encoder samples");
}

#[test]
fn out_of_sequence_sample_faults_daemon() {
    let _rt = realtime_turn();
    injected_fault_faults_daemon("oos", "sequence", "out-of-sequence encoder samples");
}

#[test]
fn protocol_version_mismatch_is_refused() {
    let _rt = realtime_turn();
    let axis = axis("proto");
    let stack = start_pair(&axis, 250, wafer_plant_config(&axis, 250, ""));
    let dir = &stack.dir;
    let out = run(
        "plant-emulator",
        &[
            "--config",
            dir.join("plant.toml").to_str().unwrap(),
            "--protocol-version",
            "99",
        ],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("protocol version mismatch"), "{err}");
    assert!(
        err.contains(&format!(
            "it speaks version {PROTOCOL_VERSION}, this process speaks 99"
        )),
        "{err}"
    );
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

/// Each case: (file name, config text, the key the message must name).
fn check_config_errors(bin_name: &str, cases: &[(&str, String, &str)]) {
    let dir = scratch(&axis(&format!("cfg-{bin_name}")));
    for (name, text, key) in cases {
        let p = write(&dir, name, text);
        let out = run(bin_name, &["--config", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!out.status.success(), "{bin_name} accepted {name}");
        let lines: Vec<&str> = err.trim().lines().collect();
        assert_eq!(lines.len(), 1, "{bin_name} {name}: not one line:\n{err}");
        assert!(
            lines[0].contains(p.to_str().unwrap()),
            "{name}: no file in {err}"
        );
        assert!(lines[0].contains(key), "{name}: key {key} not in {err}");
    }
}

#[test]
fn invalid_config_keys_each_give_one_clear_line_and_a_nonzero_exit() {
    let a = "cfg";
    let good = ismc_daemon_config(a, "", 10);
    check_config_errors(
        "servo-daemon",
        &[
            ("unknown.toml", format!("colour = 1\n{good}"), "colour"),
            (
                "type.toml",
                good.replace("kappa = 40.0", "kappa = \"strong\""),
                "kappa",
            ),
            (
                "rate.toml",
                good.replace("rate_hz = 5000.0", "rate_hz = 50000.0"),
                "rate_hz",
            ),
            (
                "prio.toml",
                good.replace("lock_memory = false", "lock_memory = false\npriority = 0"),
                "realtime.priority",
            ),
            (
                "limit.toml",
                good.replace("error_m = 0.5", "error_m = -1.0"),
                "limits.error_m",
            ),
            (
                "profile.toml",
                good.replace("[profiles.default]", "[profiles.other]"),
                "profiles.default",
            ),
            (
                "axis.toml",
                good.replace("axis = \"cfg\"", "axis = \"a/b\""),
                "axis",
            ),
            (
                "law.toml",
                good.replace("law = \"ismc\"", "law = \"magic\""),
                "magic",
            ),
        ],
    );
    let plant = wafer_plant_config(a, 100, "");
    check_config_errors(
        "plant-emulator",
        &[
            (
                "unknown.toml",
                plant.replace("noise_seed = 5000", "noise_seed = 5000\nnoise_colour = 1"),
                "noise_colour",
            ),
            (
                "model.toml",
                plant.replace("model = \"seed000\"", "model = \"seed999\""),
                "plant.model",
            ),
            (
                "timeout.toml",
                plant.replace("command_timeout_cycles = 100", "command_timeout_cycles = 0"),
                "watchdog.command_timeout_cycles",
            ),
            (
                "fault.toml",
                format!("{plant}[[fault]]\nkind = \"melt\"\nfrom_cycle = 1\n"),
                "melt",
            ),
        ],
    );
}

#[test]
fn a_user_without_access_to_the_shared_memory_is_told_so_in_one_line() {
    // iceoryx2's directory exists (this process, root, makes a node in it), owned by root and
    // closed to others as on any deployment; the tester's user is `nobody`.
    let _node = ipc_types::services::node("faults-permission-probe").expect("a node as root");
    let dir = scratch(&axis("nobody"));
    let exe = dir.join("tuner-client");
    std::fs::copy(bin("tuner-client"), &exe).expect("copy the client");
    use std::os::unix::fs::PermissionsExt;
    for p in [&dir, &exe] {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let out = std::process::Command::new("setpriv")
        .args(["--reuid=nobody", "--regid=nogroup", "--clear-groups"])
        .arg(&exe)
        .args(["--axis", "wafer-x", "status"])
        .output()
        .expect("setpriv (util-linux)");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err}");
    assert!(
        err.contains("this user may not open the axis's shared memory")
            && err.contains("deploy/HOST.md, \"Who may touch the shared memory\""),
        "{err}"
    );
}

#[test]
fn the_status_right_after_a_command_shows_its_effect() {
    let _rt = realtime_turn();
    let axis = axis("status-now");
    let stack = wafer_stack(&axis, "", true);
    // The daemon publishes its status at 10 Hz: a status read just after a command must not
    // be the one published before it.
    for i in 0..10 {
        let (cmd, state) = [("disable", "disabled"), ("enable", "enabled")][i % 2];
        command_ok(&axis, &[cmd]);
        let st = status(&axis, SECS(5));
        assert_eq!(st["state"], state, "after `{cmd}` ({i}): {st}");
    }
    stack.stop(&axis);
}
