//! The tuning guard on the wafer exchange (seed 000): quiet for the gains a tuning session
//! tries (Fig. 5's corners, the shipped ones, the least cost and the edge of boundary-layer
//! stability), tripping within milliseconds on gains far past that edge — which, saturated,
//! chatter without ever reaching the daemon's own limits.

use control::any_law::IsmcSpec;
use control::guard::{Guard, GuardLimits, GuardTrip};
use control::ismc::wafer_exchange::WaferExchange;
use control::ismc::{Derivative, IsmcGains, IsmcMode};
use control::law::Law;
use control::models::seed000;

/// The limits shipped in `deploy/config/wafer-ismc.servo.toml`.
const SHIPPED: GuardLimits = GuardLimits {
    error_m: 1e-3,
    chatter_n: 150.0,
    window: 10,
};

/// The daemon's command limit in the shipped config, N.
const COMMAND_LIMIT_N: f64 = 5000.0;

fn spec(kappa: f64, eps: f64) -> IsmcSpec {
    IsmcSpec {
        mode: IsmcMode::Smc,
        kappa,
        eps,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    }
}

/// The boundary-layer limit of κ/ε on the shipped model, N·s/m.
fn limit() -> f64 {
    control::ismc::stability::kappa_over_eps_limit(&seed000(), Derivative::Bdf2, 0.0)
        .unwrap()
        .unwrap()
}

#[test]
fn the_gains_a_tuning_session_tries_do_not_trip_the_guard() {
    let model = seed000();
    let l = limit();
    let mut gains = vec![(40.0, 0.02), (100.0, 0.0027)];
    gains.extend([(20.0, 0.015), (140.0, 0.015), (20.0, 0.002), (140.0, 0.002)]);
    // The tuner's scan and bounds: κ up to 150 N along the limit.
    gains.extend([37.5, 75.0, 112.5, 150.0].map(|k| (k, k / l)));
    for (k, e) in gains {
        let run = WaferExchange::default().run(&model, &mut spec(k, e).build(&model).unwrap());
        let tr = &run.trace;
        let mut g = Guard::new(SHIPPED);
        let trips: Vec<_> = (0..tr.e_m.len())
            .filter_map(|i| g.observe(tr.e_m[i], tr.u_sw_n[i]).map(|t| (i, t)))
            .collect();
        assert!(trips.is_empty(), "κ {k} ε {e}: {:?}", trips.first());
    }
}

#[test]
fn gains_far_past_the_boundary_layer_limit_trip_the_guard_at_rest_within_milliseconds() {
    let model = seed000();
    let exp = WaferExchange::default();
    let t = model.period_s();
    let mut stage = exp.stage(&model);
    let mut law = spec(40.0, 0.02).build(&model).unwrap();
    let hold = control::law::Setpoint::hold(0.0);
    // Settled at rest on the shipped gains, then the trial.
    for _ in 0..5000 {
        let m = stage.measure();
        let out = law.step(&hold, m.measured_m);
        stage.apply(out.u_n);
    }
    let trial = IsmcGains::new(500.0, 0.001).unwrap();
    assert!(trial.kappa() / trial.eps() > 20.0 * limit());
    law.set_gains(trial);
    let mut g = Guard::new(SHIPPED);
    let mut max_u: f64 = 0.0;
    for i in 0..5000 {
        let m = stage.measure();
        let out = law.step(&hold, m.measured_m);
        stage.apply(out.u_n);
        max_u = max_u.max(out.u_n.abs());
        if let Some(trip) = g.observe(out.error_m, out.u_sw_n) {
            assert!(matches!(trip, GuardTrip::Chatter(c) if c > SHIPPED.chatter_n));
            assert!(
                i as f64 * t < 0.01,
                "tripped after {} ms",
                i as f64 * t * 1e3
            );
            assert!(max_u < COMMAND_LIMIT_N, "the command limit came first");
            return;
        }
    }
    panic!("the guard never tripped (largest command {max_u} N)");
}

#[test]
fn the_error_band_trips_and_a_reset_forgets_the_chatter() {
    let limits = GuardLimits {
        error_m: 1e-3,
        chatter_n: 0.9,
        window: 4,
    };
    let mut g = Guard::new(limits);
    assert_eq!(g.observe(2e-3, 0.0), Some(GuardTrip::Error(2e-3)));
    assert!(matches!(g.observe(f64::NAN, 0.0), Some(GuardTrip::Error(e)) if e.is_nan()));
    let mut g = Guard::new(limits);
    // Switching ±1 N from sample to sample: Δ = 2 N; over a window of 4 its running RMS is
    // 1 N after the first difference.
    assert_eq!(g.observe(0.0, 1.0), None);
    assert!(matches!(g.observe(0.0, -1.0), Some(GuardTrip::Chatter(c)) if (c - 1.0).abs() < 1e-12));
    g.reset();
    assert_eq!(g.chatter_n(), 0.0);
    assert_eq!(g.observe(0.0, 5.0), None, "no difference across a reset");
}
