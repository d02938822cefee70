//! The fractional integral of seed 002: closed forms, the full-memory reference, and the
//! bound of the streaming form.

use control::fractional::{FullMemoryGl, GlDesign, StreamingGl, gl_weights};

/// Γ(1.5), Γ(2.5) and Γ(1.25), Γ(2.25).
const GAMMA_1_5: f64 = 0.886_226_925_452_758;
const GAMMA_2_5: f64 = 1.329_340_388_179_137;
const GAMMA_1_25: f64 = 0.906_402_477_055_477;
const GAMMA_2_25: f64 = 1.133_003_096_319_346;

/// Relative error of the full-memory GL integral of order `mu` of `x(t)` against the closed
/// form `exact` at t = 1 s, sample time `h`.
fn closed_form_error(mu: f64, h: f64, x: fn(f64) -> f64, exact: f64) -> f64 {
    let mut gl = FullMemoryGl::new(mu, h).unwrap();
    let n = (1.0 / h).round() as usize;
    let y = (0..=n).map(|k| gl.step(x(k as f64 * h))).last().unwrap();
    (y - exact).abs() / exact
}

#[test]
fn full_memory_gl_converges_to_the_integrals_of_1_and_t_at_first_order() {
    // I^μ[1](1) = 1/Γ(1+μ), I^μ[t](1) = 1/Γ(2+μ).
    let one: fn(f64) -> f64 = |_| 1.0;
    let t: fn(f64) -> f64 = |t| t;
    let cases = [
        (0.5, one, GAMMA_1_5, 1e-3),
        (0.25, one, GAMMA_1_25, 1e-3),
        (0.5, t, GAMMA_2_5, 2e-3),
        (0.25, t, GAMMA_2_25, 2e-3),
    ];
    for (mu, x, gamma, tolerance) in cases {
        let coarse = closed_form_error(mu, 1e-3, x, 1.0 / gamma);
        let fine = closed_form_error(mu, 5e-4, x, 1.0 / gamma);
        assert!(coarse < tolerance, "mu {mu}, Γ {gamma}: {coarse:e}");
        let order = (coarse / fine).log2();
        assert!(
            (order - 1.0).abs() < 0.05,
            "mu {mu}, Γ {gamma}: observed order {order}"
        );
    }
}

#[test]
fn streaming_gl_matches_full_memory_within_1e_6_over_10_s_at_10_khz() {
    let h = 1e-4;
    let n = 100_000;
    // A mixed-sign input like sig(e)^a in a loop: a slow swing, a faster ripple, a jump.
    let x = |k: usize| {
        let t = k as f64 * h;
        let e = (2.0 * std::f64::consts::PI * 1.3 * t).sin()
            + 0.3 * (2.0 * std::f64::consts::PI * 17.0 * t).sin()
            + if t > 4.0 { 0.5 } else { 0.0 };
        e.abs().sqrt().copysign(e)
    };
    let mut full = FullMemoryGl::new(0.5, h).unwrap();
    let mut full_abs = FullMemoryGl::new(0.5, h).unwrap();
    let mut fast = StreamingGl::new(0.5, h).unwrap();
    let mut fast_abs = StreamingGl::new(0.5, h).unwrap();
    let (mut worst_mixed, mut worst_positive) = (0.0_f64, 0.0_f64);
    for k in 0..n {
        let (y, y_abs) = (full.step(x(k)), full_abs.step(x(k).abs()));
        let (f, f_abs) = (fast.step(x(k)), fast_abs.step(x(k).abs()));
        if y_abs > 0.0 {
            // Any sign: the error is bounded by the tolerance times the GL of |x|.
            worst_mixed = worst_mixed.max((f - y).abs() / y_abs);
            // One sign: the error is relative to the output itself.
            worst_positive = worst_positive.max((f_abs - y_abs).abs() / y_abs);
        }
    }
    eprintln!("mixed {worst_mixed:e}, positive {worst_positive:e}");
    assert!(worst_mixed <= 1e-6, "{worst_mixed:e}");
    assert!(worst_positive <= 1e-6, "{worst_positive:e}");
}

#[test]
fn streaming_gl_reset_forgets_the_past() {
    let mut op = StreamingGl::new(0.5, 1e-4).unwrap();
    let first: Vec<f64> = (0..200).map(|k| op.step(k as f64)).collect();
    op.reset();
    let again: Vec<f64> = (0..200).map(|k| op.step(k as f64)).collect();
    assert_eq!(first, again);
}

#[test]
fn invalid_orders_are_refused() {
    for mu in [0.0, 1.0, -0.5, f64::NAN] {
        assert!(StreamingGl::new(mu, 1e-4).is_err());
        assert!(FullMemoryGl::new(mu, 1e-4).is_err());
    }
    assert!(StreamingGl::new(0.5, 0.0).is_err());
}

fn max_weight_error(order: f64, n: usize) -> f64 {
    let op = StreamingGl::new(order, 1e-4).unwrap();
    let exact = gl_weights(order, n);
    let approx = op.effective_weights(n);
    exact
        .iter()
        .zip(&approx)
        .map(|(w, a)| ((a - w) / w).abs())
        .fold(0.0, f64::max)
}

#[test]
fn streaming_weights_within_1e_6_relative_over_100_s_at_10_khz() {
    for order in [0.5, 0.25, 0.75] {
        let err = max_weight_error(order, 1_000_000);
        eprintln!("order {order}: max relative weight error {err:e}");
        assert!(err <= 1e-6, "order {order}: {err:e}");
    }
}

#[test]
fn design_formula_holds_at_its_own_horizon() {
    let design = GlDesign {
        exact_len: 32,
        horizon_samples: 1e6,
        tolerance: 1e-6,
    };
    let op = StreamingGl::with_design(0.5, 1e-4, design).unwrap();
    let n = 1_000_000;
    let exact = gl_weights(0.5, n);
    let err = exact
        .iter()
        .zip(&op.effective_weights(n))
        .map(|(w, a)| ((a - w) / w).abs())
        .fold(0.0, f64::max);
    assert!(err <= 1e-6, "{err:e}");
}
