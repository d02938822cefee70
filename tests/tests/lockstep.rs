//! Lockstep: a move over IPC (daemon and emulator as separate processes) gives traces
//! bit-identical to `control::sim::simulate` on the same law, model, disturbance and seed.
//!
//! Run them as the README does (`cargo build --workspace --release && cargo test --workspace
//! --release`): a test built with `-p servo-tests` alone can get other features of a shared
//! dependency (nalgebra) than the binaries built for the workspace, and the 8th-order ISMC
//! then differs in the last bit.

use std::time::Duration;

use control::Setpoint;
use control::any_law::LawSpec;
use control::profile::{JerkLimitedMove, MoveLimits, Profile, Scheduled};
use control::scan::{ScanProfile, ScanSpec};
use control::sim::simulate;
use control::stage::{Disturbance, LinearPlant, Plant, Stage, StageConfig, Step};
use ipc_types::{ServoState, TraceSample};
use servo_tests::*;

// The law is parsed from the same TOML the daemon's config holds: a JSON parser that is not
// correctly rounded would give a gain one ulp off.

/// Runs emulator + lockstep daemon, enables, starts the reference (`tuner-client` args:
/// a move or a scan), records the trace until `settle_cycles` after it started; returns
/// (trace, enable cycle, reference's start cycle, status).
fn run_over_ipc(
    axis: &str,
    daemon_cfg: &str,
    plant_cfg: &str,
    reference: &[&str],
    settle_cycles: u64,
) -> (Vec<TraceSample>, u64, u64, serde_json::Value) {
    let rec = record_trace(axis);
    let stack = Stack::start(axis, daemon_cfg, plant_cfg, &["--clock", "lockstep"]);
    let ke = cycle_in(&command_ok(axis, &["enable"]));
    let km = cycle_in(&command_ok(axis, reference));
    let st = wait_status(axis, Duration::from_secs(60), "the move to settle", |s| {
        s["cycle"].as_u64().unwrap_or(0) > km + settle_cycles
    });
    stack.stop(axis);
    let trace = rec.finish();
    (trace, ke, km, st)
}

/// Compares the daemon's trace with the in-process simulation, bit for bit: the reference
/// `plan(hold)` from cycle `km`, which must move the stage at least `travel_m`.
#[allow(clippy::too_many_arguments)]
fn assert_bit_identical<P: Plant + Clone, L: control::Law, R: Profile>(
    trace: &[TraceSample],
    ke: u64,
    km: u64,
    n: u64,
    mut stage: Stage<P>,
    mut law: L,
    plan: impl FnOnce(f64) -> R,
    travel_m: f64,
    period_s: f64,
) {
    // The daemon's cycles ke .. ke+n, contiguous and all Enabled.
    let start = trace
        .iter()
        .position(|t| t.cycle == ke)
        .expect("enable cycle in the trace");
    let ours = &trace[start..start + n as usize];
    for (i, t) in ours.iter().enumerate() {
        assert_eq!(
            t.cycle,
            ke + i as u64,
            "trace has a gap at {}",
            ke + i as u64
        );
        assert_eq!(
            t.state,
            ServoState::Enabled as u32,
            "not enabled at cycle {}",
            t.cycle
        );
    }
    // Before the enable the daemon output the safe command (zero force) at every cycle.
    assert!(trace.iter().filter(|t| t.cycle < ke).all(|t| t.u_n == 0.0));
    for _ in 0..ke {
        stage.measure();
        stage.apply(0.0);
    }
    let hold = stage.clone().measure().measured_m;
    let sched = Scheduled {
        profile: plan(hold),
        start_k: km,
        period_s,
    };
    let sim = simulate(
        &mut stage,
        &mut law,
        |k| {
            if k < km {
                Setpoint::hold(hold)
            } else {
                sched.at(k)
            }
        },
        n as usize,
    );
    let mut moved = 0.0f64;
    let starts: std::collections::BTreeSet<u64> =
        ours.iter().map(|t| t.profile_start_cycle).collect();
    assert!(
        starts.len() <= 2 && starts.contains(&km),
        "one reference, started at {km}: {starts:?}"
    );
    for (i, t) in ours.iter().enumerate() {
        let pairs = [
            ("r", t.r_m, sim.r_m[i]),
            ("v", t.v_mps, sim.v_mps[i]),
            ("a", t.a_mps2, sim.a_mps2[i]),
            ("y", t.y_m, sim.y_meas_m[i]),
            ("e", t.e_m, sim.e_m[i]),
            ("sliding", t.sliding, sim.sliding[i]),
            ("u_ff", t.u_ff_n, sim.u_ff_n[i]),
            ("u_fb", t.u_fb_n, sim.u_fb_n[i]),
            ("u_sw", t.u_sw_n, sim.u_sw_n[i]),
            ("u", t.u_n, sim.u_n[i]),
        ];
        for (name, got, want) in pairs {
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "{name} differs at cycle {}: ipc {got:e}, sim {want:e}",
                t.cycle
            );
        }
        moved = moved.max((t.y_m - hold).abs());
    }
    // The comparison covered a real move, not a standstill.
    assert!(moved > 0.9 * travel_m, "moved only {moved} m");
}

/// Wall-clock watchdogs far beyond any stall of this VM: lockstep is exact as long as none
/// fires.
fn lockstep(cfg: String) -> String {
    cfg.replace("max_sample_age_us = 50000", "max_sample_age_us = 2000000")
        .replace("lockstep_timeout_ms = 100", "lockstep_timeout_ms = 1000")
}

#[test]
fn lockstep_ismc_move_is_bit_identical_to_in_process_simulation() {
    let axis = axis("lock-ismc");
    let spec = "law = \"ismc\"\nmode = \"smc\"\nkappa = 40.0\neps = 0.02\n";
    let settle = 2000;
    let (trace, ke, km, st) = run_over_ipc(
        &axis,
        &lockstep(ismc_daemon_config(&axis, "", 10)),
        // An output disturbance d: under a force disturbance the disabled stage would drift
        // for as long as the enable takes to arrive.
        &calm(wafer_plant_config(&axis, 5000, "")).replace(
            "force_disturbance_n = { at_s = 0.0, value = -20.0 }",
            "output_disturbance_m = { at_s = 0.01, value = 1e-6 }",
        ),
        &["move", "--to", "0.2"],
        settle,
    );
    assert_eq!(st["loop_allocations"], 0, "the loop allocated: {st}");
    let model = control::models::seed000();
    let law = toml::from_str::<LawSpec>(spec)
        .unwrap()
        .build(model.period_s(), Some(&model))
        .unwrap();
    let cfg = StageConfig {
        disturbance: Disturbance {
            output_m: Step {
                at_s: 0.01,
                value: 1e-6,
            },
            ..Disturbance::default()
        },
        noise_std_m: 1e-9,
        noise_seed: 5000,
        extra_delay: 0,
        t0_s: 0.0,
    };
    let stage = Stage::new(
        LinearPlant::new(model.plant_fixed().unwrap()),
        model.period_s(),
        cfg,
    );
    let limits = MoveLimits {
        velocity_mps: 1.0,
        accel_mps2: 10.0,
        jerk_mps3: 1000.0,
    };
    let n = km - ke + settle;
    let plan = |hold| JerkLimitedMove::new(hold, 0.2, limits).unwrap();
    assert_bit_identical(&trace, ke, km, n, stage, law, plan, 0.2, model.period_s());
}

/// PFVSTA on the linear-motor stage over IPC in lockstep, from enable through `reference`
/// (a move or a scan) and `settle` cycles, against the simulation of `plan` from the same cycle.
fn pfvsta_bit_identical<R: Profile>(
    name: &str,
    reference: &[&str],
    daemon_extra: &str,
    settle: u64,
    plan: impl FnOnce(f64) -> R,
    travel_m: f64,
) {
    let axis = axis(name);
    let spec = "law = \"pfvsta\"\nk1 = 33.0\nk2 = 10000.0\nxi = 0.5\na = 0.5\n\
        h1 = { per_accel = 0.01, base = 40.0 }\nh2 = { per_accel = 0.01, base = 20.0 }\n";
    let (trace, ke, km, st) = run_over_ipc(
        &axis,
        &(lockstep(pfvsta_daemon_config(&axis, "", 10)) + daemon_extra),
        &calm(linear_plant_config(&axis, 10_000)),
        reference,
        settle,
    );
    assert_eq!(st["loop_allocations"], 0, "the loop allocated: {st}");
    let period_s = 1.0 / 10_000.0;
    let law = toml::from_str::<LawSpec>(spec)
        .unwrap()
        .build(period_s, None)
        .unwrap();
    let cfg = StageConfig {
        disturbance: Disturbance {
            force_n: Step {
                at_s: 0.2,
                value: 0.1,
            },
            ..Disturbance::default()
        },
        noise_std_m: 1e-7,
        noise_seed: 2,
        extra_delay: 0,
        t0_s: 0.0,
    };
    let stage = Stage::new(
        control::models::seed002().plant(period_s).unwrap(),
        period_s,
        cfg,
    );
    let n = km - ke + settle;
    assert_bit_identical(&trace, ke, km, n, stage, law, plan, travel_m, period_s);
}

#[test]
fn lockstep_pfvsta_move_is_bit_identical_to_in_process_simulation() {
    let limits = MoveLimits {
        velocity_mps: 0.1,
        accel_mps2: 10.0,
        jerk_mps3: 2000.0,
    };
    let plan = |hold| JerkLimitedMove::new(hold, 0.05, limits).unwrap();
    pfvsta_bit_identical(
        "lock-pfvsta",
        &["move", "--to", "0.05"],
        "",
        8000,
        plan,
        0.05,
    );
}

#[test]
fn lockstep_pfvsta_scan_is_bit_identical_to_in_process_simulation() {
    // Seed 002's Fig. 6a scan, shortened (the same segments, a tenth of the scan).
    let spec = ScanSpec {
        idle_s: 0.05,
        ad_s: 0.012,
        scan_s: 0.04,
        hold_s: 0.05,
        accel_mps2: 10.0,
    };
    let table = "[scans.fig6]\nidle_s = 0.05\nad_s = 0.012\nscan_s = 0.04\nhold_s = 0.05\naccel_mps2 = 10.0\n";
    let scan = ScanProfile::new(spec).unwrap();
    let n = (scan.total_s() * 10_000.0).round() as u64 + 100;
    // The scan goes forth and back from where the setpoint holds.
    let plan = |hold: f64| scan.starting_at(hold);
    pfvsta_bit_identical("lock-scan", &["scan"], table, n, plan, scan.stroke_m());
}
