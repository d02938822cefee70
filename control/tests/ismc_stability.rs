//! The κ/ε limit inside the boundary layer: eigenvalues, the Nyquist crossing and simulation agree.

use control::any_law::IsmcSpec;
use control::ismc::stability::{boundary_layer_gain_limit, kappa_over_eps_limit, sigma_map};
use control::ismc::wafer_exchange::WaferExchange;
use control::ismc::{Derivative, IsmcMode};
use control::lti::{DiscreteSs, with_input_delay};
use control::models::seed000;
use nalgebra::Complex;

fn limit(form: Derivative) -> f64 {
    let m = seed000();
    boundary_layer_gain_limit(&m.plant(), &m.controller(), m.mass_kg(), form, 1e9)
        .unwrap()
        .expect("a stable range")
        .max_kappa_over_eps
}

/// The same limit from the frequency response: 1 + g·H = 0 with H = P·M / (1 + P·C_fb), so
/// g = −1/H where H crosses the negative real axis; the smallest such g. With a command
/// delay, P is the delayed plant.
fn nyquist_limit(form: Derivative) -> f64 {
    nyquist_limit_delayed(form, 0.0, 50_000)
}

/// The Nyquist limit on a logarithmic grid of `n` frequencies, each crossing refined.
fn nyquist_limit_delayed(form: Derivative, delay_s: f64, n: usize) -> f64 {
    let m = seed000();
    let (p, c) = (
        with_input_delay(&m.plant(), delay_s).unwrap(),
        m.controller(),
    );
    let pm = p
        .series(&sigma_map(&c, m.mass_kg(), form).unwrap())
        .unwrap();
    let pc = p.series(&c).unwrap();
    let h = |f: f64| {
        let w = 2.0 * std::f64::consts::PI * f * m.period_s();
        let z = Complex::new(w.cos(), w.sin());
        pm.eval(z) / (Complex::new(1.0, 0.0) + pc.eval(z))
    };
    let mut best = f64::INFINITY;
    let f = |i: usize| 0.1 * (2499.0f64 / 0.1).powf(i as f64 / n as f64);
    for i in 1..=n {
        let (mut lo, mut hi) = (f(i - 1), f(i));
        if h(lo).im.signum() == h(hi).im.signum() {
            continue;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if h(mid).im.signum() == h(lo).im.signum() {
                lo = mid
            } else {
                hi = mid
            }
        }
        let v = h(lo);
        if v.re < 0.0 {
            best = best.min(-1.0 / v.re);
        }
    }
    best
}

#[test]
fn eigenvalue_and_nyquist_limits_agree_to_1e_6() {
    // The critical pole pair crosses the unit circle slowly (d|z|/dg ≈ 3e-8 per N·s/m for
    // BDF2): the eigenvalues of the unbalanced loop (entries from 1e-13 to 1e4) were off by
    // ~1e-7 and put the limit 7.6e-5 (backward) and 2.2e-4 (BDF2) above; balanced, they agree.
    for form in [Derivative::Backward, Derivative::Bdf2] {
        let (a, b) = (limit(form), nyquist_limit(form));
        eprintln!("{form:?}: eigenvalues {a}, Nyquist {b}, {:e}", a / b - 1.0);
        assert!(
            (a - b).abs() < 1e-6 * b,
            "{form:?}: eigenvalues {a}, Nyquist {b}"
        );
    }
}

#[test]
fn the_limit_is_the_independent_one_of_the_issue() {
    // Issue 10 item 6: an independent eigenvalue and Nyquist computation agree on these to 1e-9.
    for (form, want) in [
        (Derivative::Backward, 18_562.18),
        (Derivative::Bdf2, 23_146.12),
    ] {
        let got = kappa_over_eps_limit(&seed000(), form, 0.0)
            .unwrap()
            .unwrap();
        assert!((got - want).abs() < 0.01, "{form:?}: {got} vs {want}");
    }
}

/// The command delays of issue 12 item 5, s (T = 200 µs).
const DELAYS_S: [f64; 4] = [20e-6, 50e-6, 100e-6, 200e-6];

#[test]
fn a_command_delay_lowers_the_limit_and_nyquist_agrees() {
    let m = seed000();
    for form in [Derivative::Backward, Derivative::Bdf2] {
        let mut last = limit(form);
        assert_eq!(kappa_over_eps_limit(&m, form, 0.0).unwrap(), Some(last));
        // Continuous in d at 0: the held input state costs nothing when it holds for no time.
        let tiny = kappa_over_eps_limit(&m, form, 1e-12).unwrap().unwrap();
        assert!(
            (tiny - last).abs() < 1e-6 * last,
            "{form:?}: {tiny} vs {last}"
        );
        for d in DELAYS_S {
            let got = kappa_over_eps_limit(&m, form, d).unwrap().unwrap();
            // A coarser grid than the zero-delay check's: the crossings are as far apart.
            let nyquist = nyquist_limit_delayed(form, d, 5_000);
            eprintln!("{form:?}, d = {d:e} s: {got} (Nyquist {nyquist})");
            assert!(
                (got - nyquist).abs() < 1e-6 * nyquist,
                "{form:?}, d = {d}: eigenvalues {got}, Nyquist {nyquist}"
            );
            assert!(
                got < last,
                "{form:?}: the limit rises from {last} to {got} at {d} s"
            );
            last = got;
        }
    }
}

#[test]
fn bdf2_moves_the_limit_above_the_papers_fig6_gains() {
    let (bd, bdf2) = (limit(Derivative::Backward), limit(Derivative::Bdf2));
    assert!(bd < 100.0 / 0.005, "backward difference limit {bd}");
    assert!(bdf2 > 100.0 / 0.005, "BDF2 limit {bdf2}");
}

/// Peak |e| over the last 0.1 s of the window: bounded for a stable loop, growing otherwise.
/// The stage takes each command `delay_s` after its sample (0: the sample-aligned loop).
fn pid_tail_error(form: Derivative, kappa_over_eps: f64, delay_s: f64) -> f64 {
    let m = seed000();
    let eps = 0.005;
    let spec = IsmcSpec {
        mode: IsmcMode::Pid,
        kappa: kappa_over_eps * eps,
        eps,
        ff_delay: 3,
        derivative: form,
    };
    let exp = WaferExchange {
        window_s: 0.6,
        ..WaferExchange::default()
    };
    let mut law = spec.build(&m).unwrap();
    let run = if delay_s == 0.0 {
        exp.run(&m, &mut law)
    } else {
        exp.run_delayed(&m, &mut law, delay_s).unwrap()
    };
    let e = run.window_error();
    e[e.len() - 500..]
        .iter()
        .map(|x| x.abs())
        .fold(0.0, f64::max)
}

#[test]
fn simulation_confirms_the_limit() {
    for form in [Derivative::Backward, Derivative::Bdf2] {
        let g = limit(form);
        let below = pid_tail_error(form, 0.9 * g, 0.0);
        let above = pid_tail_error(form, 1.1 * g, 0.0);
        assert!(below < 1e-6, "{form:?} at 0.9·limit: tail error {below}");
        assert!(above > 1e-4, "{form:?} at 1.1·limit: tail error {above}");
    }
}

#[test]
fn simulation_with_the_delayed_plant_confirms_the_delayed_limit() {
    let m = seed000();
    for (form, d) in [
        (Derivative::Backward, 100e-6),
        (Derivative::Bdf2, 100e-6),
        (Derivative::Bdf2, 200e-6),
    ] {
        let g = kappa_over_eps_limit(&m, form, d).unwrap().unwrap();
        let below = pid_tail_error(form, 0.9 * g, d);
        let above = pid_tail_error(form, 1.1 * g, d);
        assert!(
            below < 1e-6,
            "{form:?}, {d} s, 0.9·limit: tail error {below}"
        );
        assert!(
            above > 1e-4,
            "{form:?}, {d} s, 1.1·limit: tail error {above}"
        );
        // And the zero-delay limit is not safe with the delay (it lies above the delayed one).
        assert!(
            pid_tail_error(form, 0.98 * limit(form), d) > 1e-4,
            "{form:?}, {d} s: stable at 0.98 of the zero-delay limit"
        );
    }
}

#[test]
fn the_loop_is_stable_just_above_zero_gain() {
    // With g → 0 the integrator pole sits just inside z = 1; the limit search starts there.
    let m = seed000();
    let l = control::ismc::stability::boundary_layer_loop(
        &m.plant(),
        &m.controller(),
        m.mass_kg(),
        Derivative::Bdf2,
        1.0,
    )
    .unwrap();
    let r = l.spectral_radius();
    assert!(r < 1.0 && r > 0.999, "{r}");
    let _ = DiscreteSs::gain(1.0, m.period_s());
}
