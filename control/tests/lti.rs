//! LTI building blocks against closed forms.

use control::lti::{ContinuousSs, DiscreteSs, FixedSs};
use nalgebra::{Complex, DMatrix, DVector, RowDVector, SVector};

const T: f64 = 1e-3;

fn z_at(f: f64) -> Complex<f64> {
    let w = 2.0 * std::f64::consts::PI * f * T;
    Complex::new(w.cos(), w.sin())
}

/// 1/(m s²) as a continuous system.
fn double_integrator(m: f64) -> ContinuousSs {
    ContinuousSs::new(
        DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]),
        DVector::from_column_slice(&[0.0, 1.0 / m]),
        RowDVector::from_row_slice(&[1.0, 0.0]),
        0.0,
    )
    .unwrap()
}

#[test]
fn zoh_of_a_double_integrator_is_the_textbook_form() {
    // ZOH of 1/(m s²): T²(z + 1) / (2m (z − 1)²).
    let m = 3.0;
    let d = double_integrator(m).zoh(T).unwrap();
    for f in [1.0, 10.0, 100.0, 400.0] {
        let z = z_at(f);
        let want = (z + 1.0) * (T * T / (2.0 * m)) / ((z - 1.0) * (z - 1.0));
        let got = d.eval(z);
        assert!(
            (got - want).norm() < 1e-10 * want.norm(),
            "{f} Hz: {got} vs {want}"
        );
    }
}

#[test]
fn zoh_of_a_first_order_lag_matches_exp() {
    // a/(s + a) → (1 − e^{−aT}) / (z − e^{−aT}).
    let a = 50.0;
    let c = ContinuousSs::new(
        DMatrix::from_element(1, 1, -a),
        DVector::from_element(1, a),
        RowDVector::from_element(1, 1.0),
        0.0,
    )
    .unwrap();
    let d = c.zoh(T).unwrap();
    let p = (-a * T).exp();
    assert!((d.a[(0, 0)] - p).abs() < 1e-14);
    assert!((d.b[0] - (1.0 - p)).abs() < 1e-14);
}

#[test]
fn series_parallel_and_feedback_compose_transfer_functions() {
    let g1 = DiscreteSs::biquad([0.2, 0.1, 0.0, 1.0, -1.2, 0.5], T).unwrap();
    let g2 = DiscreteSs::biquad([0.0, 1.0, 0.3, 1.0, -0.4, 0.1], T).unwrap();
    let series = g2.series(&g1).unwrap();
    let parallel = g1.parallel(&g2).unwrap();
    let fb = g1.feedback(&g2).unwrap();
    for f in [3.0, 40.0, 210.0] {
        let z = z_at(f);
        let (h1, h2) = (g1.eval(z), g2.eval(z));
        assert!((series.eval(z) - h1 * h2).norm() < 1e-12);
        assert!((parallel.eval(z) - (h1 + h2)).norm() < 1e-12);
        assert!((fb.eval(z) - h1 / (1.0 + h1 * h2)).norm() < 1e-12);
    }
}

#[test]
fn feedback_with_feedthrough_on_both_sides() {
    let g = DiscreteSs::biquad([0.5, 0.1, 0.0, 1.0, -0.3, 0.0], T).unwrap();
    let k = DiscreteSs::gain(2.0, T);
    let fb = g.feedback(&k).unwrap();
    let z = z_at(17.0);
    let h = g.eval(z);
    assert!((fb.eval(z) - h / (1.0 + 2.0 * h)).norm() < 1e-12);
}

#[test]
fn poles_and_stability() {
    let g = DiscreteSs::biquad([1.0, 0.0, 0.0, 1.0, -1.0, 0.5], T).unwrap(); // |p| = √0.5
    assert!((g.spectral_radius() - 0.5f64.sqrt()).abs() < 1e-12);
    assert!(g.is_stable());
    let unstable = DiscreteSs::biquad([1.0, 0.0, 0.0, 1.0, -2.5, 1.0], T).unwrap(); // real poles 2 and 0.5
    assert!(!unstable.is_stable());
    assert!((unstable.spectral_radius() - 2.0).abs() < 1e-12);
}

#[test]
fn fixed_step_equals_the_impulse_response() {
    let g = DiscreteSs::from_sos(
        &[
            [0.2, 0.1, 0.05, 1.0, -1.2, 0.5],
            [1.0, -0.3, 0.0, 1.0, -0.2, 0.01],
        ],
        T,
    )
    .unwrap();
    let fixed: FixedSs<4> = (&g).try_into().unwrap();
    let mut x = SVector::zeros();
    let y: Vec<f64> = (0..30)
        .map(|k| fixed.step(&mut x, if k == 0 { 1.0 } else { 0.0 }))
        .collect();
    for (a, b) in y.iter().zip(g.impulse_response(30)) {
        assert!((a - b).abs() < 1e-15);
    }
    assert!(FixedSs::<3>::try_from(&g).is_err());
}

#[test]
fn delay_is_a_pure_shift() {
    let d = DiscreteSs::delay(3, T);
    assert_eq!(d.impulse_response(6), [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
}

#[test]
fn mismatched_sizes_and_rates_are_errors() {
    assert!(
        DiscreteSs::new(
            DMatrix::zeros(2, 2),
            DVector::zeros(3),
            RowDVector::zeros(2),
            0.0,
            T
        )
        .is_err()
    );
    assert!(
        DiscreteSs::gain(1.0, T)
            .series(&DiscreteSs::gain(1.0, 2.0 * T))
            .is_err()
    );
    assert!(DiscreteSs::gain(1.0, 0.0).period_s == 0.0);
    assert!(
        DiscreteSs::new(
            DMatrix::zeros(0, 0),
            DVector::zeros(0),
            RowDVector::zeros(0),
            0.0,
            -1.0
        )
        .is_err()
    );
}
