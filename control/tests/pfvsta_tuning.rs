//! PFVSTA self-tuning (issue 15): the forward sensitivities match central differences of
//! the simulated loop, and the tuned gains lower the scan RMS by at least 20 % at 10 and
//! 5 kHz on a noise sample the tuner never saw.

use control::any_law::{LawSpec, PfvstaSpec};
use control::models::{Seed002, seed002};
use control::scan::ScanPhase;
use control::seed002_scan::ScanExperiment;
use control::sta::sensitivity::{PfvstaParam, Signals, Smoothing, sensitivities};
use control::sta::tuning::{ScanTuning, TunerConfig, tuned_params, tuning_scan};

fn printed(model: &Seed002) -> PfvstaSpec {
    match model.fig6_printed["PFVSTA"] {
        LawSpec::Pfvsta(s) => s,
        other => panic!("PFVSTA gains are {}", other.name()),
    }
}

fn experiment(rate_hz: f64, noise_std_m: f64, noise_seed: u64) -> ScanExperiment {
    ScanExperiment {
        period_s: 1.0 / rate_hz,
        noise_std_m,
        noise_seed,
        step_disturbance: true,
    }
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    num / den
}

/// ∂(r − y_measured)/∂θ from the tangent on the true plant, and by central differences of
/// the simulation with steps of `relative_step` θ, over the whole run.
fn tangent_and_fd(
    exp: ScanExperiment,
    spec: PfvstaSpec,
    param: PfvstaParam,
    relative_step: f64,
    smoothing: Smoothing,
) -> (Vec<f64>, Vec<f64>) {
    let model = seed002();
    let tuning = ScanTuning::new(&model, exp).unwrap();
    let run = tuning.run(&spec).unwrap();
    let plant = model.plant_fixed(exp.period_s).unwrap();
    let tangent = sensitivities(
        Signals::from(&run.trace),
        &spec,
        exp.period_s,
        &plant,
        &[param],
        smoothing,
    )
    .unwrap()
    .remove(0);
    let theta = param.get(&spec);
    let h = theta * relative_step;
    let e = |v: f64| tuning.run(&param.with(spec, v)).unwrap().trace.e_m;
    let (p, m) = (e(theta + h), e(theta - h));
    let fd = p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect();
    (tangent, fd)
}

/// Secants this narrow are derivatives wherever the run does not pass within δ of a kink.
const EXACT: Smoothing = Smoothing {
    e_m: 1e-14,
    s_mps: 1e-12,
};

/// The finite-difference step of `param` at `spec`, `relative` of θ, and for a slope in
/// |r̈| the step that moves the gain at the peak acceleration as much as its base's step
/// does. Over 1e-9..1e-2 relative the mismatch falls to a floor and rises again: smaller,
/// rounding in the simulated error; larger, a step that moves a sample across e = 0 or
/// s = 0, where the law has a kink (Φ1, sig(e)^a) or a jump (Φ2). With noise s crosses 0
/// every few samples, and at 5 kHz (the printed gains chatter there) a step of 1e-6 in a
/// already moves a crossing: the mismatch is then ~1, so the noisy check steps by 1e-7.
fn fd_step(model: &Seed002, spec: &PfvstaSpec, param: PfvstaParam, relative: f64) -> f64 {
    let peak = model.scan.accel_mps2;
    match param {
        PfvstaParam::H1PerAccel => relative * spec.h1.base / peak,
        PfvstaParam::H2PerAccel => relative * spec.h2.base / peak,
        p => relative * p.get(spec),
    }
}

/// Asserts the tangent within 1 % (relative 2-norm over the run) of central differences.
fn check_against_fd(noise_std_m: f64, relative: f64, params: &[PfvstaParam]) {
    let model = seed002();
    let spec = printed(&model);
    for rate_hz in [10_000.0, 5_000.0] {
        for &param in params {
            let step = fd_step(&model, &spec, param, relative) / param.get(&spec);
            let exp = experiment(rate_hz, noise_std_m, 7);
            let (tangent, fd) = tangent_and_fd(exp, spec, param, step, EXACT);
            let d = rel_diff(&tangent, &fd);
            assert!(
                d < 1e-2,
                "{rate_hz} Hz, σ {noise_std_m} m, {}: mismatch {d:e}",
                param.name()
            );
        }
    }
}

#[test]
fn sensitivities_match_central_differences_without_noise() {
    let params: Vec<PfvstaParam> = PfvstaParam::ALL
        .into_iter()
        .filter(|&p| p != PfvstaParam::Xi && p != PfvstaParam::K2)
        .collect();
    check_against_fd(0.0, 1e-6, &params);
}

/// The tangent is the derivative of the very run, noise and chattering included.
#[test]
fn sensitivities_match_central_differences_with_noise() {
    use PfvstaParam::*;
    check_against_fd(1e-8, 1e-7, &[K1, A, H1Base, H2Base]);
}

/// The tuner's wide secants (δ_s = 1e-3 m/s) are not the derivative of one run (they
/// differ from it by 80-100 % in 2-norm), but of J smoothed over the noise: the gradient
/// they give has the sign of J's change over ±10 % of each parameter that matters.
#[test]
fn smoothed_cost_gradient_points_downhill_at_both_rates() {
    use PfvstaParam::*;
    let model = seed002();
    let spec = printed(&model);
    let cfg = TunerConfig::default();
    for rate_hz in [10_000.0, 5_000.0] {
        let tuning = ScanTuning::new(&model, experiment(rate_hz, 1e-8, 7)).unwrap();
        let sens = tuning
            .cost_sensitivities(&spec, cfg.smoothing, 0.1)
            .unwrap();
        for s in sens.iter().filter(|s| [K1, A, H1Base].contains(&s.param)) {
            let tangent = s.from_tangent.unwrap();
            assert_eq!(
                tangent.signum(),
                s.finite_difference.signum(),
                "{rate_hz} Hz, {}: θ∂J/∂θ {tangent:e} from the tangent, {:e} over ±10 %",
                s.param.name(),
                s.finite_difference
            );
        }
    }
}

/// k2 weighs sig(e)^{1/a} = e|e| with e in m: at the printed gains its effect on e is below
/// what a finite difference of the simulation resolves, and the tangent says so.
#[test]
fn k2_has_no_resolvable_sensitivity() {
    let model = seed002();
    let spec = printed(&model);
    let exp = experiment(10_000.0, 1e-8, 7);
    let run = ScanTuning::new(&model, exp).unwrap().run(&spec).unwrap();
    let cols = sensitivities(
        Signals::from(&run.trace),
        &spec,
        exp.period_s,
        &model.plant_fixed(exp.period_s).unwrap(),
        &[PfvstaParam::K1, PfvstaParam::K2],
        EXACT,
    )
    .unwrap();
    let norm = |c: &[f64], theta: f64| theta * c.iter().map(|x| x * x).sum::<f64>().sqrt();
    let ratio = norm(&cols[1], spec.k2) / norm(&cols[0], spec.k1);
    assert!(ratio < 1e-6, "θ-scaled ∂e/∂k2 over ∂e/∂k1: {ratio:e}");
}

#[test]
fn tuned_gains_cut_scan_rms_by_a_fifth_at_10_and_5_khz() {
    let model = seed002();
    let spec = printed(&model);
    for rate_hz in [10_000.0, 5_000.0] {
        // Tuned on one noise sample, checked on another (that of examples/pfvsta_scan.rs).
        let scan = tuning_scan(1.0 / rate_hz);
        assert_ne!(scan.noise_seed, 2);
        let tuning = ScanTuning::new(&model, scan).unwrap();
        let tuned = tuning
            .tune(
                spec,
                &tuned_params(&spec),
                &TunerConfig::default(),
                30,
                |_| {},
            )
            .unwrap();
        let check = ScanTuning::new(&model, experiment(rate_hz, scan.noise_std_m, 2)).unwrap();
        let scan_rms = |s: &PfvstaSpec| check.run(s).unwrap().phase_stats(ScanPhase::Scan).rms_m;
        let (before, after) = (scan_rms(&spec), scan_rms(&tuned.best));
        assert!(
            after <= 0.8 * before,
            "{rate_hz} Hz: scan RMS {:.4} µm printed, {:.4} µm tuned ({:?})",
            before * 1e6,
            after * 1e6,
            tuned.best
        );
    }
}
