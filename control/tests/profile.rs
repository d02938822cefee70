//! The jerk-limited move: limits respected, continuous, on target.

use control::profile::{JerkLimitedMove, MoveLimits, Profile, Scheduled};

fn check(from: f64, to: f64, lim: MoveLimits) {
    let mv = JerkLimitedMove::new(from, to, lim).unwrap();
    let n = 20_000;
    let dt = mv.duration_s() / n as f64;
    let mut prev = mv.sample(0.0);
    for i in 1..=n {
        let s = mv.sample(i as f64 * dt);
        assert!(
            s.velocity_mps.abs() <= lim.velocity_mps * (1.0 + 1e-9),
            "{s:?}"
        );
        assert!(s.accel_mps2.abs() <= lim.accel_mps2 * (1.0 + 1e-9), "{s:?}");
        // Continuity of position and velocity; acceleration changes at most J·dt.
        assert!((s.position_m - prev.position_m).abs() <= lim.velocity_mps * dt * 1.0001 + 1e-12);
        assert!((s.velocity_mps - prev.velocity_mps).abs() <= lim.accel_mps2 * dt * 1.0001 + 1e-12);
        assert!((s.accel_mps2 - prev.accel_mps2).abs() <= lim.jerk_mps3 * dt * 1.0001 + 1e-9);
        prev = s;
    }
    let end = mv.sample(mv.duration_s() + 1.0);
    assert_eq!(end.position_m, to);
    assert_eq!((end.velocity_mps, end.accel_mps2), (0.0, 0.0));
    let just_before = mv.sample(mv.duration_s() - 1e-9);
    assert!((just_before.position_m - to).abs() < 1e-9);
    assert_eq!(mv.sample(-1.0).position_m, from);
}

#[test]
fn long_move_cruises_within_limits() {
    let lim = MoveLimits {
        velocity_mps: 1.0,
        accel_mps2: 10.0,
        jerk_mps3: 1000.0,
    };
    check(0.0, 0.2, lim);
    let mv = JerkLimitedMove::new(0.0, 0.2, lim).unwrap();
    // 2 × (jerk 0.01 + constant 0.09 + jerk 0.01) + cruise 0.09 s
    assert!(
        (mv.duration_s() - 0.31).abs() < 1e-12,
        "{}",
        mv.duration_s()
    );
}

#[test]
fn short_moves_drop_cruise_and_constant_acceleration() {
    let lim = MoveLimits {
        velocity_mps: 1.0,
        accel_mps2: 10.0,
        jerk_mps3: 1000.0,
    };
    check(0.0, 0.05, lim); // no cruise
    check(0.0, 1e-4, lim); // no constant acceleration either
    check(0.3, -0.1, lim); // backwards
}

#[test]
fn velocity_limited_before_acceleration() {
    check(
        0.0,
        0.5,
        MoveLimits {
            velocity_mps: 0.05,
            accel_mps2: 10.0,
            jerk_mps3: 1000.0,
        },
    );
}

#[test]
fn bad_limits_are_refused() {
    let ok = MoveLimits {
        velocity_mps: 1.0,
        accel_mps2: 10.0,
        jerk_mps3: 1000.0,
    };
    assert!(
        JerkLimitedMove::new(
            0.0,
            1.0,
            MoveLimits {
                jerk_mps3: 0.0,
                ..ok
            }
        )
        .is_err()
    );
    assert!(
        JerkLimitedMove::new(
            0.0,
            1.0,
            MoveLimits {
                accel_mps2: f64::NAN,
                ..ok
            }
        )
        .is_err()
    );
    assert!(JerkLimitedMove::new(0.0, f64::INFINITY, ok).is_err());
}

#[test]
fn scheduled_profile_starts_at_its_sample() {
    let lim = MoveLimits {
        velocity_mps: 1.0,
        accel_mps2: 10.0,
        jerk_mps3: 1000.0,
    };
    let s = Scheduled {
        profile: JerkLimitedMove::new(0.0, 0.2, lim).unwrap(),
        start_k: 100,
        period_s: 1e-3,
    };
    assert_eq!(s.at(50).position_m, 0.0);
    assert_eq!(s.at(100).position_m, 0.0);
    assert!(s.at(101).accel_mps2 > 0.0);
    assert_eq!(s.end_k(), 410);
    assert_eq!(s.at(410).position_m, 0.2);
    assert!(s.at(409).position_m < 0.2);
}
