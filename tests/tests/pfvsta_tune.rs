//! PFVSTA self-tuned over IPC in lockstep (issue 15): the daemon runs PFVSTA with the
//! printed Fig. 6 gains at 10 and at 5 kHz on the seed-002 emulator (10 nm noise, the 0.1 V
//! input step on); `tune --law pfvsta --reset-law --commit` tries each experiment's gains
//! under a lease on the daemon's scan and commits the best. The committed gains' scan RMS,
//! measured afterwards on noise no experiment saw, is at least a fifth below the printed
//! gains', which are measured the same way before the tuning.

use std::time::Duration;

use servo_tests::*;

/// The envelope the tuner moves k1, a, h1 and h2 in (`control::sta::tuning::tuned_params`:
/// within 100x of the printed gains, a in [0.2, 1]).
const ENVELOPE: &str = "\n[gain_envelope.ranges]\nk1 = [0.0, 3300.0]\na = [0.2, 1.0]\n\
    h1_base = [0.0, 4000.0]\nh2_base = [0.0, 2000.0]\n";

/// Seed 002's Fig. 6a scan.
const SCAN: &str =
    "\n[scans.fig6]\nidle_s = 0.2\nad_s = 0.012\nscan_s = 0.4\nhold_s = 0.2\naccel_mps2 = 10.0\n";

/// One `measure --scan fig6` after a reset of the law (as each experiment starts).
fn measure(axis: &str) -> serde_json::Value {
    for kind in ["disable", "enable"] {
        command_ok(axis, &[kind]);
    }
    let (ok, text) = tuner(axis, &["measure", "--scan", "fig6", "--json"]);
    assert!(ok, "{text}");
    serde_json::from_str(text.trim()).expect("measure JSON")
}

fn rms_nm(m: &serde_json::Value, phase: &str) -> f64 {
    m["phases"][phase]["rms_m"].as_f64().unwrap_or(f64::NAN) * 1e9
}

fn tuned_over_ipc(rate_hz: u32) {
    let _turn = realtime_turn();
    let axis = axis(&format!("pfvsta-tune-{}k", rate_hz / 1000));
    let rate = format!("rate_hz = {rate_hz}.0");
    let cfg = pfvsta_daemon_config(&axis, "", 10)
        .replace("rate_hz = 10000.0", &rate)
        .replace("max_sample_age_us = 50000", "max_sample_age_us = 2000000")
        .replace("lockstep_timeout_ms = 100", "lockstep_timeout_ms = 1000");
    let plant = braked(calm(linear_plant_config(&axis, 10_000)))
        .replace("rate_hz = 10000.0", &rate)
        .replace("noise_std_m = 1e-7", "noise_std_m = 1e-8");
    let state = scratch(&axis).join("state");
    let stack = Stack::start(
        &axis,
        &(cfg + ENVELOPE + SCAN),
        &plant,
        &[
            "--clock",
            "lockstep",
            "--state-dir",
            state.to_str().unwrap(),
        ],
    );
    command_ok(&axis, &["enable"]);
    let printed = measure(&axis);

    let (ok, text) = tuner(
        &axis,
        &[
            "tune",
            "--law",
            "pfvsta",
            "--scan",
            "fig6",
            "--reset-law",
            "--iterations",
            "30",
            "--commit",
            "--json",
        ],
    );
    assert!(ok, "{text}");
    let json = text
        .lines()
        .find(|l| l.starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON in {text}"));
    let tune: serde_json::Value = serde_json::from_str(json).expect("tune JSON");
    let rows = tune["iterations"].as_array().expect("iterations");
    assert_eq!(rows.len(), 30, "{tune}");
    let best = &tune["best"];
    let first_cost = rows[0]["cost"].as_f64().unwrap();
    assert!(
        best["cost"].as_f64().unwrap() < first_cost,
        "the tuning lowered J over the scan: {best} from {first_cost:e}"
    );
    // The committed gains are the best ones, in force after the session.
    let (ok, gains) = tuner(&axis, &["gains", "get", "--json"]);
    assert!(ok, "{gains}");
    let gains: serde_json::Value = serde_json::from_str(gains.trim()).unwrap();
    for (name, key) in [("k1", "k1"), ("a", "a")] {
        assert_eq!(
            gains[name].as_f64(),
            best["gains"][key].as_f64(),
            "{gains} against {best}"
        );
    }
    assert_eq!(gains["version"], gains["committed_version"], "{gains}");

    let tuned = measure(&axis);
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["loop_allocations"], 0, "the loop allocated: {st}");
    assert_eq!(st["state"], "enabled", "{st}");
    stack.stop(&axis);

    let row = |what: &str, m: &serde_json::Value| {
        format!(
            "{what}: idle {:.2} nm, A/D {:.2} nm, scan {:.2} nm",
            rms_nm(m, "idle"),
            rms_nm(m, "accel_decel"),
            rms_nm(m, "constant_velocity")
        )
    };
    eprintln!(
        "{rate_hz} Hz over IPC in lockstep, {} experiments:\n  {}\n  {}\n  tuned gains {}",
        rows.len(),
        row("printed", &printed),
        row("tuned", &tuned),
        best["gains"]
    );
    let (before, after) = (
        rms_nm(&printed, "constant_velocity"),
        rms_nm(&tuned, "constant_velocity"),
    );
    assert!(
        after <= 0.8 * before,
        "{rate_hz} Hz: scan RMS {before:.2} nm printed, {after:.2} nm tuned"
    );
}

#[test]
fn pfvsta_tuned_over_ipc_in_lockstep_at_10_khz_cuts_the_scan_rms_by_a_fifth() {
    tuned_over_ipc(10_000);
}

#[test]
fn pfvsta_tuned_over_ipc_in_lockstep_at_5_khz_cuts_the_scan_rms_by_a_fifth() {
    tuned_over_ipc(5_000);
}
