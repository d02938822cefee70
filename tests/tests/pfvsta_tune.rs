//! PFVSTA self-tuned over IPC in lockstep (issue 15): the daemon runs PFVSTA with the
//! printed Fig. 6 gains at 10 and at 5 kHz on the seed-002 emulator (10 nm noise, the 0.1 V
//! input step on); `tune --law pfvsta --reset-law --commit` tries each experiment's gains
//! under a lease on the daemon's scan and commits the best. The committed gains' scan RMS,
//! measured afterwards on noise no experiment saw, is at least a fifth below the printed
//! gains', which are measured the same way before the tuning.
//!
//! The RMS is of the true error r − p, as in the paper and the simulation's tables: the
//! trace has r − y = r − p − n, and the test, which knows the emulator's noise (its seed,
//! one draw per plant cycle from cycle 0), adds n back. The measured error's RMS, which a
//! real stage would report, is printed beside it: it has the 10 nm of noise in it.

use std::time::Duration;

use control::noise::GaussianNoise;
use ipc_types::{TraceSample, trace_flags};
use servo_tests::*;

/// The emulator's noise (`linear_plant_config`: seed 2), σ as configured here.
const NOISE: (f64, u64) = (1e-8, 2);

/// RMS of the measured and of the true error per phase of one scan, nm.
#[derive(Debug, Clone, Copy)]
struct Rms {
    measured: [f64; 3],
    truth: [f64; 3],
}

const PHASES: [&str; 3] = ["idle", "A/D", "scan"];

/// The envelope the tuner moves k1, a, h1 and h2 in (`control::sta::tuning::tuned_params`:
/// within 100x of the printed gains, a in [0.2, 1]).
const ENVELOPE: &str = "\n[gain_envelope.ranges]\nk1 = [0.0, 3300.0]\na = [0.2, 1.0]\n\
    h1_base = [0.0, 4000.0]\nh2_base = [0.0, 2000.0]\n";

/// Seed 002's Fig. 6a scan, each constant-velocity part 2 s instead of 0.4 s: every
/// experiment over IPC sees new noise (the simulation the same), and J's spread from one
/// noise sample to the next, 2.5 % over 0.4 s scans at 10 kHz, stalled the accept test
/// on a lucky draw; over 2 s it is about 1 %.
const SCAN: &str =
    "\n[scans.fig6]\nidle_s = 0.2\nad_s = 0.012\nscan_s = 2.0\nhold_s = 0.2\naccel_mps2 = 10.0\n";

/// One `measure --scan fig6` after a reset of the law (as each experiment starts), its
/// trace taken beside it: the RMS per phase (idle in the scan, A/D, constant velocity).
fn measure(axis: &str) -> Rms {
    for _ in 0..3 {
        for kind in ["disable", "enable"] {
            command_ok(axis, &[kind]);
        }
        let trace = record_trace(axis);
        let (ok, text) = tuner(axis, &["measure", "--scan", "fig6", "--json"]);
        assert!(ok, "{text}");
        let samples = trace.finish();
        let scan: Vec<&TraceSample> = samples
            .iter()
            .filter(|s| s.flags & trace_flags::PROFILE_ACTIVE != 0)
            .collect();
        if scan.windows(2).all(|w| w[1].cycle == w[0].cycle + 1) && !scan.is_empty() {
            return rms(&scan);
        }
        eprintln!("the test's trace lost samples of the scan: measuring again");
    }
    panic!("the test's trace lost samples of three scans in a row");
}

fn rms(scan: &[&TraceSample]) -> Rms {
    let last = scan.last().map_or(0, |s| s.cycle);
    let mut draws = GaussianNoise::new(NOISE.0, NOISE.1);
    let noise: Vec<f64> = (0..=last).map(|_| draws.sample()).collect();
    let mut sums = [[0.0; 2]; 3];
    let mut n = [0usize; 3];
    for s in scan {
        let phase = match (s.a_mps2 != 0.0, s.v_mps != 0.0) {
            (true, _) => 1,
            (false, true) => 2,
            (false, false) => 0,
        };
        sums[phase][0] += s.e_m * s.e_m;
        sums[phase][1] += (s.e_m + noise[s.cycle as usize]).powi(2);
        n[phase] += 1;
    }
    let of = |i: usize| std::array::from_fn(|p| (sums[p][i] / n[p].max(1) as f64).sqrt() * 1e9);
    Rms {
        measured: of(0),
        truth: of(1),
    }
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
    std::fs::create_dir_all(&state).unwrap();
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

    let dir = &stack.dir;
    let file = dir.join("session.mcap");
    let mut rec = start_recorder(
        &axis,
        dir,
        &file,
        &["--daemon-config", dir.join("servo.toml").to_str().unwrap()],
    );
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
    assert!(all_or_converged(&tune["iterations"], 30), "{tune}");
    let best = &tune["best"];
    let first_cost = rows[0]["cost"].as_f64().unwrap();
    assert!(
        best["cost"].as_f64().unwrap() < first_cost,
        "the tuning lowered J over the scan: {best} from {first_cost:e}"
    );
    // The committed gains are the best ones, in force after the session.
    let gains = gains_json(&axis);
    for (name, key) in [("k1", "k1"), ("a", "a")] {
        assert_eq!(
            gains[name].as_f64(),
            best["gains"][key].as_f64(),
            "{gains} against {best}"
        );
    }
    assert_eq!(gains["version"], gains["committed_version"], "{gains}");

    // offline on the recording of the session gives the live table: the same cut of the
    // same samples through the same update, also where the live tuner lost trace samples
    // that the recorder kept and ran that trial again (offline takes the last run).
    let (offline, offline_stderr) =
        from_the_recording(&mut rec, &["offline", file.to_str().unwrap(), "--json"]);
    let offline: serde_json::Value = serde_json::from_str(&offline).expect("JSON");
    assert_eq!(
        offline["iterations"], tune["iterations"],
        "{offline_stderr}"
    );
    let repeats = text.matches("repeating the experiment").count();
    eprintln!("{repeats} experiments run again live; offline's table is the live one");

    let tuned = measure(&axis);
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["loop_allocations"], 0, "the loop allocated: {st}");
    assert_eq!(st["state"], "enabled", "{st}");
    stack.stop(&axis);

    let row = |what: &str, r: &Rms| {
        let cells: Vec<String> = (0..3)
            .map(|p| {
                format!(
                    "{} {:.2} nm ({:.2} measured)",
                    PHASES[p], r.truth[p], r.measured[p]
                )
            })
            .collect();
        format!("{what}: {}", cells.join(", "))
    };
    for r in rows {
        let t = &r["tried"];
        eprintln!(
            "  {:>2} J {:.4e} {:8} k1 {:8.2} a {:.3} h1 {:7.2} h2 {:7.2}",
            r["k"],
            r["cost"].as_f64().unwrap_or(f64::NAN),
            r["verdict"].as_str().unwrap_or(""),
            t["k1"].as_f64().unwrap_or(f64::NAN),
            t["a"].as_f64().unwrap_or(f64::NAN),
            t["h1"]["base"].as_f64().unwrap_or(f64::NAN),
            t["h2"]["base"].as_f64().unwrap_or(f64::NAN)
        );
    }
    eprintln!(
        "{rate_hz} Hz over IPC in lockstep, {} experiments:\n  {}\n  {}\n  tuned gains {}",
        rows.len(),
        row("printed", &printed),
        row("tuned", &tuned),
        best["gains"]
    );
    // The noise is added back right: the true error is the smaller (the loop does not
    // follow most of the noise), by about the noise's σ in quadrature.
    assert!(
        printed.truth[2] < printed.measured[2],
        "true {:.2} nm, measured {:.2} nm: the noise was not added back in step",
        printed.truth[2],
        printed.measured[2]
    );
    let (before, after) = (printed.truth[2], tuned.truth[2]);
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

#[test]
fn pfvsta_sweep_over_two_parameters_in_simulation_writes_the_grid_and_agrees_with_tune() {
    let dir = scratch("pfvsta-sweep");
    let out = dir.join("sweep");
    let (ok, text) = tuner(
        "pfvsta-sweep",
        &[
            "sweep",
            "--law",
            "pfvsta",
            "--simulate",
            "--x",
            "k1=33:333:3",
            "--y",
            "a=0.5:0.7:3",
            "--iterations",
            "4",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(ok, "{text}");
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "k1,a,cost_m2");
    assert_eq!(lines.len(), 10, "{csv}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(
        summary["path"].as_array().map(Vec::len),
        Some(4),
        "{summary}"
    );
    assert!(std::fs::metadata(out.join("sweep.png")).unwrap().len() > 1000);
    // The grid's corner at the printed gains is the very experiment `tune` starts with.
    let at_printed: f64 = lines[1].split(',').nth(2).unwrap().parse().unwrap();
    let (ok, text) = tuner(
        "pfvsta-sweep",
        &[
            "tune",
            "--law",
            "pfvsta",
            "--simulate",
            "--iterations",
            "1",
            "--json",
        ],
    );
    assert!(ok, "{text}");
    let tune: serde_json::Value =
        serde_json::from_str(text.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
    assert_eq!(tune["iterations"][0]["cost"].as_f64(), Some(at_printed));
    // A larger k1 and a lower J over the moving phases than the printed gains', as the
    // tuning finds.
    let least = &summary["grid_min"];
    assert!(least["cost"].as_f64().unwrap() < at_printed, "{least}");
    assert!(least["k1"].as_f64().unwrap() > 33.0, "{least}");
}
