//! The κ/ε limit inside the boundary layer: eigenvalues, the Nyquist crossing and simulation agree.

use control::any_law::IsmcSpec;
use control::ismc::{Derivative, IsmcMode};
use control::ismc_stability::{boundary_layer_gain_limit, sigma_map};
use control::lti::DiscreteSs;
use control::models::seed000;
use control::wafer_exchange::WaferExchange;
use nalgebra::Complex;

fn limit(form: Derivative) -> f64 {
    let m = seed000();
    boundary_layer_gain_limit(&m.plant(), &m.controller(), m.mass_kg(), form, 1e9)
        .unwrap()
        .expect("a stable range")
        .max_kappa_over_eps
}

/// The same limit from the frequency response: 1 + g·H = 0 with H = P·M / (1 + P·C_fb), so
/// g = −1/H where H crosses the negative real axis; the smallest such g.
fn nyquist_limit(form: Derivative) -> f64 {
    let m = seed000();
    let (p, c) = (m.plant(), m.controller());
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
    let n = 50_000;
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
fn eigenvalue_and_nyquist_limits_agree() {
    for form in [Derivative::Backward, Derivative::Bdf2] {
        let (a, b) = (limit(form), nyquist_limit(form));
        // The critical pole pair crosses the unit circle slowly (d|z|/dg ≈ 3e-8 per N·s/m for
        // BDF2), so the ~1e-7 accuracy of the eigenvalues of this badly scaled 19-state loop
        // moves the eigenvalue estimate by a few N·s/m: agreement to 5e-4 is what they allow.
        assert!(
            (a - b).abs() < 5e-4 * a,
            "{form:?}: eigenvalues {a}, Nyquist {b}"
        );
    }
}

#[test]
fn bdf2_moves_the_limit_above_the_papers_fig6_gains() {
    let (bd, bdf2) = (limit(Derivative::Backward), limit(Derivative::Bdf2));
    assert!(bd < 100.0 / 0.005, "backward difference limit {bd}");
    assert!(bdf2 > 100.0 / 0.005, "BDF2 limit {bdf2}");
}

/// Peak |e| over the last 0.1 s of the window: bounded for a stable loop, growing otherwise.
fn pid_tail_error(form: Derivative, kappa_over_eps: f64) -> f64 {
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
    let run = exp.run(&m, &mut spec.build(&m).unwrap());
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
        let below = pid_tail_error(form, 0.9 * g);
        let above = pid_tail_error(form, 1.1 * g);
        assert!(below < 1e-6, "{form:?} at 0.9·limit: tail error {below}");
        assert!(above > 1e-4, "{form:?} at 1.1·limit: tail error {above}");
    }
}

#[test]
fn the_loop_is_stable_just_above_zero_gain() {
    // With g → 0 the integrator pole sits just inside z = 1; the limit search starts there.
    let m = seed000();
    let l = control::ismc_stability::boundary_layer_loop(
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
