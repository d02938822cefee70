//! The seed-000 models as shipped: structure, mass, filters, and the linear loop.

use control::lti::{DiscreteSs, loop_margins};
use control::models::seed000;
use nalgebra::Complex;

const T: f64 = 1.0 / 5000.0;

/// A discrete root mapped to the s-plane: (natural frequency in Hz, damping ratio).
fn s_plane(z: Complex<f64>) -> (f64, f64) {
    let s = z.ln() / T;
    (s.norm() / (2.0 * std::f64::consts::PI), -s.re / s.norm())
}

fn quadratic_roots(c2: f64, c1: f64, c0: f64) -> [Complex<f64>; 2] {
    let disc = Complex::new(c1 * c1 - 4.0 * c2 * c0, 0.0).sqrt();
    [(-c1 + disc) / (2.0 * c2), (-c1 - disc) / (2.0 * c2)]
}

fn controller_zeros() -> Vec<Complex<f64>> {
    seed000()
        .controller_sections()
        .iter()
        .flat_map(|s| {
            if s[0] == 0.0 {
                vec![-s[2] / s[1]]
                    .into_iter()
                    .map(|r| Complex::new(r, 0.0))
                    .collect::<Vec<_>>()
            } else {
                quadratic_roots(s[0], s[1], s[2]).to_vec()
            }
        })
        .collect()
}

#[test]
fn plant_has_two_poles_at_one_and_the_rest_stable() {
    let poles = seed000().plant().poles();
    assert_eq!(poles.len(), 8);
    let at_one = poles
        .iter()
        .filter(|p| (**p - Complex::new(1.0, 0.0)).norm() < 1e-6)
        .count();
    assert_eq!(at_one, 2, "poles: {poles:?}");
    for p in poles
        .iter()
        .filter(|p| (**p - Complex::new(1.0, 0.0)).norm() >= 1e-6)
    {
        assert!(p.norm() < 1.0, "unstable plant pole {p}");
    }
}

#[test]
fn cascade_state_space_matches_the_second_order_sections() {
    let model = seed000();
    let freqs: Vec<f64> = (1..=249).map(|i| i as f64 * 10.0).collect();
    for (ss, sos) in [
        (model.plant(), model.plant_sos()),
        (model.controller(), model.controller_sos()),
    ] {
        for (a, b) in ss
            .freq_response(&freqs)
            .iter()
            .zip(sos.freq_response(&freqs))
        {
            assert!((a - b).norm() <= 1e-9 * b.norm(), "{a} vs {b}");
        }
    }
}

#[test]
fn implied_mass_from_the_double_integrator() {
    // Near z = 1 the plant is the ZOH double integrator T²(z+1)/(2m(z−1)²), so
    // (z−1)² P(z) → T²/m. Two small offsets and a linear extrapolation remove the O(δ) term.
    let p = seed000().plant();
    let lim = |d: f64| (p.eval(Complex::new(1.0 + d, 0.0)) * d * d).re;
    let (d1, d2) = (1e-5, 2e-5);
    let at_zero = 2.0 * lim(d1) - lim(d2);
    let m = T * T / at_zero;
    assert!(
        (m - seed000().mass_kg()).abs() < 0.05,
        "implied mass {m} kg"
    );
    assert!(
        (128.0..=151.0).contains(&m),
        "{m} outside what the printed digits allow"
    );
}

#[test]
fn controller_notches_at_115_and_200_hz() {
    let notches: Vec<(f64, f64)> = controller_zeros()
        .into_iter()
        .filter(|z| z.im > 1e-9)
        .map(s_plane)
        .filter(|(_, zeta)| *zeta < 0.1)
        .collect();
    assert_eq!(notches.len(), 2, "lightly damped zero pairs: {notches:?}");
    let mut f: Vec<f64> = notches.iter().map(|n| n.0).collect();
    f.sort_by(f64::total_cmp);
    assert!((f[0] - 115.0).abs() < 2.0, "{f:?}");
    assert!((f[1] - 200.0).abs() < 2.0, "{f:?}");
}

#[test]
fn controller_low_pass_at_120_hz_and_pd_below() {
    let model = seed000();
    let c = model.controller();
    let poles: Vec<(f64, f64)> = c
        .poles()
        .into_iter()
        .filter(|p| p.im > 0.0)
        .map(s_plane)
        .collect();
    assert!(
        poles
            .iter()
            .any(|(f, zeta)| (f - 120.0).abs() < 1.0 && (zeta - 0.59).abs() < 0.02),
        "{poles:?}"
    );
    // Below the filters C_fb is the PD kp + kv s: DC gain kp, and kv s at a few Hz.
    let (kp, kv) = model.pd_gains();
    let dc = c.eval(Complex::new(1.0, 0.0)).re;
    assert!((dc - kp).abs() < 1e-6 * kp, "DC gain {dc}");
    let f = 2.0;
    let w = 2.0 * std::f64::consts::PI * f;
    let pd = Complex::new(kp, kv * w);
    let cf = c.freq_response(&[f])[0];
    assert!(
        (cf.norm() / pd.norm() - 1.0).abs() < 0.02,
        "|C(2 Hz)| {} vs PD {}",
        cf.norm(),
        pd.norm()
    );
}

#[test]
fn closed_loop_is_stable_with_the_margins_of_the_note() {
    let model = seed000();
    let open = model.plant().series(&model.controller()).unwrap();
    let closed = open.feedback(&DiscreteSs::gain(1.0, T)).unwrap();
    assert!(closed.is_stable(), "radius {}", closed.spectral_radius());
    let m = loop_margins(&open, 0.5).expect("a crossover");
    assert!((m.crossover_hz - 18.0).abs() < 1.5, "{m:?}");
    assert!((m.phase_margin_deg - 29.0).abs() < 3.0, "{m:?}");
    assert!((m.gain_margin_db - 10.0).abs() < 1.5, "{m:?}");
}

#[test]
fn printed_model_is_unusable_as_the_note_says() {
    // The companion form with the printed digits has no pole at 1 and an unstable pair.
    let row = [
        6.164, -1.056, 0.4204, -0.1059, 0.03431, -0.01383, 0.006253, -0.001202,
    ];
    let sub = [16.0, 4.0, 4.0, 2.0, 1.0, 0.5, 0.5];
    let mut a = nalgebra::DMatrix::zeros(8, 8);
    for j in 0..8 {
        a[(0, j)] = row[j];
    }
    for i in 0..7 {
        a[(i + 1, i)] = sub[i];
    }
    let eig = a.complex_eigenvalues();
    let radius = eig.iter().map(|p| p.norm()).fold(0.0, f64::max);
    assert!(radius > 1.2, "printed plant radius {radius}");
}
