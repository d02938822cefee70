//! The brake (issue 11 item 1): a stage braked mid-move at speed stops where it is, and when
//! released with no force it stays there (it used to keep its velocity and lurch).

use control::models::{seed000, seed002};
use control::stage::{Plant, Stage, StageConfig};

/// Drives `stage` with `force_n` for `accelerate` samples, brakes it for `braked` samples,
/// then releases it with zero force for `released` samples; returns the true positions of the
/// braked and released samples (the first is the one the brake came on at), and the speed
/// then (m per sample).
fn brake_mid_move<P: Plant>(
    stage: &mut Stage<P>,
    force_n: f64,
    accelerate: usize,
    mut release: impl FnMut(&mut Stage<P>),
) -> (Vec<f64>, f64) {
    let mut last = 0.0;
    let mut speed = 0.0;
    for _ in 0..accelerate {
        let y = stage.measure().position_m;
        speed = y - last;
        last = y;
        stage.apply(force_n);
    }
    let mut positions = Vec::new();
    for _ in 0..7500 {
        positions.push(stage.measure().position_m);
        stage.hold();
    }
    for _ in 0..5000 {
        positions.push(stage.measure().position_m);
        release(stage);
    }
    (positions, speed)
}

fn assert_stays(positions: &[f64], speed: f64, what: &str) {
    let held = positions[0];
    let worst = positions
        .iter()
        .map(|y| (y - held).abs())
        .fold(0.0, f64::max);
    let first_step = (positions[7501] - positions[7500]).abs();
    eprintln!(
        "{what}: speed {speed:e} m/sample, held at {held} m, worst {worst:e} m, first step after release {first_step:e} m"
    );
    assert!(worst < 1e-12, "{what}: moved {worst:e} m from {held} m");
    assert!(
        first_step < 1e-15,
        "{what}: first step after release {first_step:e} m"
    );
}

#[test]
fn a_wafer_stage_braked_at_1_m_per_s_stays_put_when_released() {
    let m = seed000();
    let t = m.period_s();
    // 10 m/s² for 0.1 s: 1 m/s, 5 cm travelled.
    let force = 10.0 * m.mass_kg();
    let mut stage = Stage::new(
        control::stage::LinearPlant::new(m.plant_fixed().unwrap()),
        t,
        StageConfig::default(),
    );
    let (y, speed) = brake_mid_move(&mut stage, force, 500, |s| s.apply(0.0));
    assert!((speed / t - 1.0).abs() < 0.05, "speed {} m/s", speed / t);
    assert_stays(&y, speed, "seed 000");

    let mut stage = Stage::new(m.delayed_plant().unwrap(), t, StageConfig::default());
    let (y, _) = brake_mid_move(&mut stage, force, 500, |s| s.apply_delayed(0.0, 0.4 * t));
    assert_stays(&y, speed, "seed 000, delayed commands");
}

#[test]
fn a_linear_motor_braked_at_1_m_per_s_stays_put_when_released() {
    let s = seed002();
    let t = 1e-4;
    let mut stage = Stage::new(s.plant(t).unwrap(), t, StageConfig::default());
    let (y, speed) = brake_mid_move(&mut stage, 1.0, 3000, |s| s.apply(0.0));
    assert!((speed / t - 1.0).abs() < 0.05, "speed {} m/s", speed / t);
    assert_stays(&y, speed, "seed 002");

    let mut stage = Stage::new(s.delayed_plant(t).unwrap(), t, StageConfig::default());
    let (y, _) = brake_mid_move(&mut stage, 1.0, 3000, |s| s.apply_delayed(0.0, 0.7 * t));
    assert_stays(&y, speed, "seed 002, delayed commands");
}

/// A braked stage takes the force the loop commands on release, from rest: the same motion
/// as a stage that was never moved, shifted to the held position.
#[test]
fn on_release_the_stage_starts_from_rest_with_the_commanded_force() {
    let m = seed000();
    let t = m.period_s();
    let mut moved = Stage::new(m.delayed_plant().unwrap(), t, StageConfig::default());
    for _ in 0..300 {
        moved.apply(2000.0);
    }
    moved.hold();
    let held = moved.measure().position_m;
    let mut fresh = Stage::new(m.delayed_plant().unwrap(), t, StageConfig::default());
    for k in 0..2000 {
        let u = 500.0 * (k as f64 * 0.01).sin();
        let (a, b) = (
            moved.measure().position_m - held,
            fresh.measure().position_m,
        );
        assert!((a - b).abs() < 1e-12, "sample {k}: {a} vs {b}");
        moved.apply_delayed(u, 0.3 * t);
        fresh.apply_delayed(u, 0.3 * t);
    }
}
