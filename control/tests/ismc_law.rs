//! The ISMC law on hand-computed steps, its feedforward delay, gain changes, and that a step
//! does not allocate.

#[path = "common/alloc_counter.rs"]
mod alloc_counter;

use control::any_law::IsmcSpec;
use control::ismc::wafer_exchange::WaferExchange;
use control::ismc::{Derivative, Ismc, IsmcGains, IsmcMode, IsmcParams};
use control::law::{Law, Setpoint};
use control::lti::FixedSs;
use control::models::seed000;
use nalgebra::{RowSVector, SMatrix, SVector};

/// A law small enough to follow by hand: ΔT = 0.5 s, m = 2 kg (γ = 0.5), and C_fb a pure
/// gain of 4 N/m behind one sample of delay, u_fb(k) = 4·e(k−1).
fn hand_law(mode: IsmcMode, derivative: Derivative) -> Ismc {
    let mut b = SVector::<f64, 8>::zeros();
    b[0] = 1.0;
    let mut c = RowSVector::<f64, 8>::zeros();
    c[0] = 4.0;
    let cfb = FixedSs {
        a: SMatrix::zeros(),
        b,
        c,
        d: 0.0,
    };
    let params = IsmcParams {
        cfb,
        mass_kg: 2.0,
        period_s: 0.5,
        ff_delay: 3,
        mode,
        derivative,
    };
    Ismc::new(params, IsmcGains::new(3.0, 1.5).unwrap()).unwrap()
}

fn run(law: &mut Ismc, measured: &[f64]) -> Vec<control::LawOutput> {
    measured
        .iter()
        .map(|&y| law.step(&Setpoint::hold(1.0), y))
        .collect()
}

#[test]
fn sigma_is_backward_derivative_plus_gamma_integral_of_ufb() {
    // e = [1, 0.5, 0.75]. k0: primed, σ = 0. k1: u_fb = 4, I = 2, de = −1, σ = −1 + 1 = 0.
    // k2: u_fb = 2, I = 3, de = 0.5, σ = 0.5 + 1.5 = 2.
    let out = run(
        &mut hand_law(IsmcMode::Pid, Derivative::Backward),
        &[0.0, 0.5, 0.25],
    );
    let sigma: Vec<f64> = out.iter().map(|o| o.sliding).collect();
    let ufb: Vec<f64> = out.iter().map(|o| o.u_fb_n).collect();
    assert_eq!(ufb, [0.0, 4.0, 2.0]);
    assert_eq!(sigma, [0.0, 0.0, 2.0]);
}

#[test]
fn bdf2_derivative_on_hand_steps() {
    // k1: (3·0.5 − 4·1 + 1)/1 = −1.5, σ = −0.5. k2: (2.25 − 2 + 1)/1 = 1.25, σ = 2.75.
    let out = run(
        &mut hand_law(IsmcMode::Pid, Derivative::Bdf2),
        &[0.0, 0.5, 0.25],
    );
    let sigma: Vec<f64> = out.iter().map(|o| o.sliding).collect();
    assert_eq!(sigma, [0.0, -0.5, 2.75]);
}

#[test]
fn pd_pid_and_smc_modes_on_hand_steps() {
    // Constant e = 1: u_fb = [0, 4, 4], I = [0, 2, 4], σ = [0, 1, 2]; κ = 3, ε = 1.5.
    let measured = [0.0, 0.0, 0.0];
    let sw = |mode| {
        run(&mut hand_law(mode, Derivative::Backward), &measured)
            .iter()
            .map(|o| o.u_sw_n)
            .collect::<Vec<_>>()
    };
    assert_eq!(sw(IsmcMode::Pd), [0.0, 0.0, 0.0]);
    assert_eq!(sw(IsmcMode::Pid), [0.0, 2.0, 4.0], "κσ/ε");
    assert_eq!(
        sw(IsmcMode::Smc),
        [0.0, 2.0, 3.0],
        "κ·sat(σ/ε) saturates at κ"
    );
    let out = run(
        &mut hand_law(IsmcMode::Smc, Derivative::Backward),
        &measured,
    );
    for o in &out {
        assert_eq!(o.u_n, o.u_ff_n + o.u_fb_n + o.u_sw_n);
        assert_eq!(o.error_m, 1.0);
    }
}

#[test]
fn feedforward_is_mass_times_acceleration_exactly_three_samples_late() {
    let mut law = hand_law(IsmcMode::Pd, Derivative::Backward);
    let uff: Vec<f64> = (0..8)
        .map(|k| {
            let a = if k == 1 { 5.0 } else { 0.0 };
            let sp = Setpoint {
                position_m: 0.0,
                velocity_mps: 0.0,
                accel_mps2: a,
            };
            law.step(&sp, 0.0).u_ff_n
        })
        .collect();
    assert_eq!(uff, [0.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0]);
}

#[test]
fn gain_change_between_steps_keeps_every_state() {
    let model = seed000();
    let spec = IsmcSpec {
        mode: IsmcMode::Smc,
        kappa: 100.0,
        eps: 0.005,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    };
    let exp = WaferExchange::default();
    let sched = exp.schedule(model.period_s());
    let mut law = spec.build(&model).unwrap();
    // Drive the law through half the move on a recorded measurement so its state is rich.
    let run = exp.run(&model, &mut spec.build(&model).unwrap());
    let half = run.window_start / 2;
    for k in 0..half {
        law.step(&sched.at(k as u64), run.trace.y_meas_m[k]);
    }
    let mut changed = law.clone();
    let new = IsmcGains::new(60.0, 0.002).unwrap();
    changed.set_gains(new);
    assert_eq!(changed.gains(), new);
    for k in half..half + 50 {
        let (a, b) = (
            law.step(&sched.at(k as u64), run.trace.y_meas_m[k]),
            changed.step(&sched.at(k as u64), run.trace.y_meas_m[k]),
        );
        // Same state: the linear parts and σ agree exactly; only the switching part differs,
        // by what the gains imply.
        assert_eq!(a.u_fb_n, b.u_fb_n);
        assert_eq!(a.u_ff_n, b.u_ff_n);
        assert_eq!(a.sliding, b.sliding);
        assert_eq!(b.u_sw_n, 60.0 * (b.sliding / 0.002).clamp(-1.0, 1.0));
    }
    // A reset, by contrast, does lose the state.
    let mut reset = law.clone();
    reset.reset();
    let k = half + 50;
    let (a, b) = (
        law.step(&sched.at(k as u64), run.trace.y_meas_m[k]),
        reset.step(&sched.at(k as u64), run.trace.y_meas_m[k]),
    );
    assert_ne!(a.u_fb_n, b.u_fb_n);
}

#[test]
fn invalid_gains_are_refused() {
    assert!(IsmcGains::new(f64::NAN, 0.005).is_err());
    assert!(IsmcGains::new(-1.0, 0.005).is_err());
    assert!(IsmcGains::new(100.0, 0.0).is_err());
    assert!(IsmcGains::new(100.0, f64::INFINITY).is_err());
    assert!(IsmcGains::new(0.0, 0.005).is_ok());
}

#[test]
fn negative_zero_kappa_is_zero() {
    let g = IsmcGains::new(-0.0, 0.005).unwrap();
    assert!(g.kappa().is_sign_positive(), "kappa {}", g.kappa());
    assert_eq!(format!("{}", g.kappa()), "0");
}

#[test]
fn ismc_step_allocates_nothing() {
    let model = seed000();
    let spec = IsmcSpec {
        mode: IsmcMode::Smc,
        kappa: 100.0,
        eps: 0.005,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    };
    let mut law = spec.build(&model).unwrap();
    let sched = WaferExchange::default().schedule(model.period_s());
    let mut acc = 0.0;
    let n = alloc_counter::allocations_during(|| {
        for k in 0..20_000u64 {
            let out = law.step(&sched.at(k), 1e-6 * (k as f64).sin());
            acc += out.u_n;
            if k == 10_000 {
                law.set_gains(IsmcGains::new(50.0, 0.01).unwrap());
            }
        }
    });
    assert!(acc.is_finite());
    assert_eq!(n, 0, "the ISMC step allocated {n} times in 20000 steps");
}

#[test]
fn the_allocation_counter_sees_allocations() {
    let n = alloc_counter::allocations_during(|| {
        let v: Vec<u64> = (0..100).collect();
        assert_eq!(v.len(), 100);
    });
    assert!(n >= 1);
}
