//! The seed-002 laws: the switching functions in closed form, the surfaces, the plant, the
//! scan, no allocation in the step, and the paper's claims that this reproduction upholds.

#[path = "common/alloc_counter.rs"]
mod alloc_counter;

use control::law::{Law, Setpoint};
use control::models::seed002;
use control::profile::Profile;
use control::scan::{ErrorStats, ScanPhase, ScanProfile, ValidScan};
use control::seed002_scan::ScanExperiment;
use control::sta::{Surface, SurfaceParams, Switching, alpha};

#[test]
fn phi2_is_phi1_prime_times_phi1_and_bounded_at_zero() {
    for sw in [
        Switching::Proposed,
        Switching::Classic { h3: 43.0 },
        Switching::Classic { h3: 0.0 },
    ] {
        for s in [1e-6_f64, 1e-3, 0.1, 0.7, 1.0, 3.0, 40.0, -2e-4, -0.5, -7.0] {
            let d = 1e-7 * s.abs();
            let numeric = (sw.phi1(s + d) - sw.phi1(s - d)) / (2.0 * d) * sw.phi1(s);
            let closed = sw.phi2(s);
            assert!(
                (closed - numeric).abs() <= 1e-6 * numeric.abs().max(1.0),
                "{sw:?} s={s}: {closed} vs {numeric}"
            );
        }
        // The limit at 0± is ±1/2 although Φ1' is unbounded there.
        assert!((sw.phi2(1e-300) - 0.5).abs() < 1e-6, "{sw:?}");
        assert!((sw.phi2(-1e-300) + 0.5).abs() < 1e-6, "{sw:?}");
        assert_eq!(sw.phi2(0.0), 0.0);
        assert_eq!(sw.phi1(0.0), 0.0);
    }
}

#[test]
fn alpha_runs_from_one_half_to_two() {
    assert_eq!(alpha(0.0), 0.5);
    assert!((alpha(1.0) - 1.25).abs() < 1e-15);
    assert!((alpha(1e12) - 2.0).abs() < 1e-9);
    assert_eq!(alpha(-3.0), alpha(3.0));
}

#[test]
fn linear_surface_is_e_dot_plus_k2_e() {
    let mut lss = Surface::new(SurfaceParams::linear(1200.0), 1e-4).unwrap();
    let out = lss.step(2e-6, -3e-4);
    assert!((out.s - (-3e-4 + 1200.0 * 2e-6)).abs() < 1e-18);
    assert_eq!(out.fractional_rate, 0.0);
    assert!((out.power_rate - 1200.0 * -3e-4).abs() < 1e-15);
}

#[test]
fn fractional_rate_is_the_exact_difference_of_the_fractional_term_in_s() {
    let p = SurfaceParams {
        k1: 33.0,
        k2: 0.0,
        xi: 0.5,
        a: 0.5,
    };
    let mut surface = Surface::new(p, 1e-4).unwrap();
    let mut previous_term = 0.0;
    for k in 0..500 {
        let e = 1e-5 * (k as f64 * 0.01).sin();
        let out = surface.step(e, 0.0);
        // With ė = 0 and k2 = 0, s is the fractional term alone.
        assert!(
            (out.fractional_rate - (out.s - previous_term) / 1e-4).abs()
                <= 1e-9 * out.fractional_rate.abs().max(1e-9)
        );
        previous_term = out.s;
    }
}

#[test]
fn plant_matches_the_closed_form_ramp_of_k_over_s_s_plus_tv() {
    let model = seed002();
    let (k, tv) = (model.plant.k, model.plant.tv);
    for period_s in [1e-4, 2e-4] {
        let sys = model.plant_fixed(period_s).unwrap();
        let mut x = nalgebra::SVector::<f64, 2>::zeros();
        let n = (0.5 / period_s) as usize;
        for _ in 0..n {
            sys.advance(&mut x, 0.1);
        }
        let t = n as f64 * period_s;
        let exact = 0.1 * k / tv * (t - (1.0 - (-tv * t).exp()) / tv);
        assert!(
            (sys.output(&x, 0.0) - exact).abs() < 1e-12 * exact,
            "{period_s}"
        );
    }
}

#[test]
fn a_scan_started_elsewhere_is_the_same_scan_shifted_and_holds_its_start() {
    let scan = ScanProfile::new(seed002().scan).unwrap();
    let moved = scan.starting_at(0.1);
    assert!((moved.stroke_m() - scan.stroke_m()).abs() < 1e-15);
    for t in [0.0, 0.205, 0.3, 0.5, 0.7, 1.0] {
        let (a, b) = (scan.sample(t), moved.sample(t));
        assert!((b.position_m - a.position_m - 0.1).abs() < 1e-15, "{t}");
        assert_eq!(
            (a.velocity_mps, a.accel_mps2),
            (b.velocity_mps, b.accel_mps2)
        );
    }
    assert_eq!(moved.sample(-1.0), Setpoint::hold(0.1));
    assert_eq!(moved.sample(10.0), Setpoint::hold(0.1));
}

#[test]
fn scan_profile_has_the_papers_timing_and_stroke() {
    let scan = ScanProfile::new(seed002().scan).unwrap();
    // 10 m/s² for 12 ms: 0.12 m/s; stroke 0.12·0.4 + 10·0.012² = 0.04944 m.
    assert!((scan.stroke_m() - 0.04944).abs() < 1e-12);
    assert!((scan.sample(0.3).velocity_mps - 0.12).abs() < 1e-12);
    assert!((scan.sample(0.4).position_m - 0.02328).abs() < 1e-9);
    assert_eq!(scan.phase(0.1), ScanPhase::Idle);
    assert_eq!(scan.phase(0.205), ScanPhase::AccelDecel);
    assert_eq!(scan.phase(0.5), ScanPhase::Scan);
    assert_eq!(scan.phase(0.7), ScanPhase::Idle);
    assert_eq!(scan.sample(10.0), Setpoint::hold(0.0));
    // Position and velocity are continuous across every boundary.
    let h = 1e-5;
    let mut prev = scan.sample(0.0);
    for k in 1..(scan.total_s() / h) as usize {
        let sp = scan.sample(k as f64 * h);
        assert!((sp.position_m - prev.position_m).abs() < 0.13 * h * 1.01);
        assert!((sp.velocity_mps - prev.velocity_mps).abs() < 10.0 * h * 1.01 + 1e-12);
        prev = sp;
    }
}

#[test]
fn acceleration_step_on_a_sample_is_not_lost_to_rounding() {
    let scan = ScanProfile::new(seed002().scan).unwrap();
    // The deceleration starts at 0.2 + 0.012 + 0.4 s: sample 6120 at 10 kHz.
    assert_eq!(scan.sample(6120.0 * 1e-4).accel_mps2, -10.0);
    assert_eq!(scan.sample(6119.0 * 1e-4).accel_mps2, 0.0);
}

#[test]
fn valid_scan_measures_follow_their_definitions() {
    // 10 samples: a decaying error, then inside ±1 from sample 4 on.
    let e = [5.0, -3.0, 2.0, 1.5, 0.9, -0.5, 0.4, -0.3, 0.2, 0.1];
    let v = ValidScan::of(&e, 0.8, 1.0);
    assert_eq!(v.e_s_m, 2.0, "max |e| over the last 8 of 10 samples");
    assert_eq!(v.tp_over_ts, 0.6, "inside ±1 for the last 6 of 10 samples");
    let s = ErrorStats::of([3.0, -4.0]);
    assert!((s.rms_m - 12.5_f64.sqrt()).abs() < 1e-15);
    assert_eq!(s.max_m, 4.0);
}

#[test]
fn every_seed002_law_steps_without_allocating() {
    let model = seed002();
    for (name, spec) in &model.fig6_printed {
        let mut law = spec.build(1e-4, None).unwrap();
        let sp = Setpoint {
            position_m: 1e-3,
            velocity_mps: 0.1,
            accel_mps2: 10.0,
        };
        law.step(&sp, 0.0);
        let n = alloc_counter::allocations_during(|| {
            for k in 0..20_000 {
                std::hint::black_box(law.step(&sp, 1e-9 * k as f64));
            }
        });
        assert_eq!(n, 0, "{name} allocated in step");
    }
}

#[test]
fn reset_repeats_a_run_bit_for_bit() {
    let model = seed002();
    let exp = ScanExperiment {
        period_s: 1e-4,
        noise_std_m: 1e-8,
        noise_seed: 7,
        step_disturbance: true,
    };
    let mut law = model.fig6_printed["PFVSTA"].build(1e-4, None).unwrap();
    let first = exp.run(&model, &mut law).unwrap();
    let again = exp.run(&model, &mut law).unwrap();
    assert_eq!(first.trace.u_n, again.trace.u_n);
}

fn scan_stats(name: &str, period_s: f64) -> [ErrorStats; 3] {
    let model = seed002();
    let exp = ScanExperiment {
        period_s,
        noise_std_m: 1e-8,
        noise_seed: 2,
        step_disturbance: true,
    };
    let mut law = model.fig6_printed[name].build(period_s, None).unwrap();
    let run = exp.run(&model, &mut law).unwrap();
    assert!(run.is_bounded(), "{name} at {period_s} s");
    [ScanPhase::Idle, ScanPhase::AccelDecel, ScanPhase::Scan].map(|p| run.phase_stats(p))
}

#[test]
fn feedforward_is_essential_pfvsta_beats_ifvsta_tenfold_in_every_phase() {
    for period_s in [1e-4, 2e-4] {
        let (with, without) = (
            scan_stats("PFVSTA", period_s),
            scan_stats("IFVSTA", period_s),
        );
        for (w, wo) in with.iter().zip(&without) {
            assert!(10.0 * w.rms_m < wo.rms_m, "{period_s}: {w:?} vs {wo:?}");
        }
    }
}

#[test]
fn pfvsta_has_the_smallest_rms_error_in_the_accel_and_scan_phases_at_10_khz() {
    let pfvsta = scan_stats("PFVSTA", 1e-4);
    for other in ["LVGSTA", "FCGSTA", "VGPID", "IFVSTA"] {
        let o = scan_stats(other, 1e-4);
        for phase in [1, 2] {
            assert!(
                pfvsta[phase].rms_m < o[phase].rms_m,
                "{other} phase {phase}: {:?} vs {:?}",
                pfvsta[phase],
                o[phase]
            );
        }
    }
}

#[test]
fn pfvsta_rejects_the_step_disturbance_within_50_nm() {
    let model = seed002();
    let exp = ScanExperiment {
        period_s: 1e-4,
        noise_std_m: 0.0,
        noise_seed: 0,
        step_disturbance: true,
    };
    let mut law = model.fig6_printed["PFVSTA"].build(1e-4, None).unwrap();
    let run = exp.run(&model, &mut law).unwrap();
    let at = run.step_at_s.unwrap();
    assert!(
        (at - 0.4).abs() < 0.01,
        "the step comes on at 0.023 m, about 0.4 s: {at}"
    );
    let i = run.trace.index_at(at);
    let j = run.trace.index_at(at + 0.1);
    let e: Vec<f64> = run.error_m().collect();
    let worst = e[i..j].iter().fold(0.0_f64, |m, e| m.max(e.abs()));
    assert!(worst < 5e-8, "{worst:e}");
}

fn quiet_run(spec: &control::any_law::LawSpec, period_s: f64) -> control::seed002_scan::ScanRun {
    let model = seed002();
    let exp = ScanExperiment {
        period_s,
        noise_std_m: 0.0,
        noise_seed: 0,
        step_disturbance: true,
    };
    exp.run(&model, &mut spec.build(period_s, None).unwrap())
        .unwrap()
}

#[test]
fn printed_cgsta_gains_chatter_at_the_sample_rate_and_an_eighth_of_them_does_not() {
    let model = seed002();
    let control::any_law::LawSpec::Cgsta(printed) = model.fig6_printed["CGSTA"] else {
        panic!("CGSTA entry is not a CGSTA spec");
    };
    let run = quiet_run(&control::any_law::LawSpec::Cgsta(printed), 1e-4);
    // Without noise a smooth command changes little from sample to sample; h1 = 1500 makes
    // the command alternate with an amplitude of tens of volts.
    assert!(
        run.du_rms() > run.u_rms(),
        "du {} u {}",
        run.du_rms(),
        run.u_rms()
    );
    assert!(run.u_rms() > 10.0);
    let eighth = control::any_law::CgstaSpec {
        h1: printed.h1 / 8.0,
        h2: printed.h2 / 8.0,
        ..printed
    };
    let run = quiet_run(&control::any_law::LawSpec::Cgsta(eighth), 1e-4);
    assert!(
        run.du_rms() < run.u_rms(),
        "du {} u {}",
        run.du_rms(),
        run.u_rms()
    );
}

#[test]
fn printed_vgpid_gains_are_stable_at_10_khz_and_unstable_at_5_khz() {
    let spec = seed002().fig6_printed["VGPID"];
    assert!(quiet_run(&spec, 1e-4).is_bounded());
    assert!(!quiet_run(&spec, 2e-4).is_bounded());
}
