//! The (κ, ε) gradients: lifted and forward forms agree, and both match finite differences
//! of the simulated error.

use control::any_law::IsmcSpec;
use control::ismc::gradient::{
    ErrorGradients, SensitivityModel, gradients_forward, gradients_lifted,
};
use control::ismc::wafer_exchange::{Run, WaferExchange};
use control::ismc::{Derivative, IsmcMode};
use control::models::seed000;

fn experiment() -> WaferExchange {
    // A shorter rest keeps the lifted matrices small; the sensitivities settle within it.
    WaferExchange {
        pre_roll_s: 0.2,
        ..WaferExchange::default()
    }
}

fn run_at(mode: IsmcMode, kappa: f64, eps: f64) -> Run {
    let model = seed000();
    let spec = IsmcSpec {
        mode,
        kappa,
        eps,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    };
    experiment().run(&model, &mut spec.build(&model).unwrap())
}

fn gradients(mode: IsmcMode, kappa: f64, eps: f64) -> (Run, ErrorGradients, ErrorGradients) {
    let model = seed000();
    let sm = SensitivityModel::new(&model, Derivative::Bdf2).unwrap();
    let run = run_at(mode, kappa, eps);
    let gains = control::ismc::IsmcGains::new(kappa, eps).unwrap();
    let w = run.window_start..run.window_end;
    let fwd = gradients_forward(&sm, &run.trace.sliding, gains, mode, w.clone());
    let lift = gradients_lifted(&sm, &run.trace.sliding, gains, mode, w).unwrap();
    (run, fwd, lift)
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

#[test]
fn lifted_and_forward_gradients_agree() {
    for (mode, kappa, eps) in [
        (IsmcMode::Smc, 100.0, 0.005),
        (IsmcMode::Smc, 40.0, 0.002),
        (IsmcMode::Pid, 50.0, 0.005),
    ] {
        let (run, fwd, lift) = gradients(mode, kappa, eps);
        assert_eq!(fwd.de_dkappa.len(), run.window_end - run.window_start);
        let (dk, de) = (
            rel_diff(&fwd.de_dkappa, &lift.de_dkappa),
            rel_diff(&fwd.de_deps, &lift.de_deps),
        );
        assert!(
            dk < 1e-9 && de < 1e-9,
            "{mode:?} κ={kappa} ε={eps}: ∂e/∂κ {dk:e}, ∂e/∂ε {de:e}"
        );
        assert!(fwd.de_dkappa.iter().any(|g| g.abs() > 0.0));
    }
}

#[test]
fn gradients_match_central_finite_differences() {
    for (mode, kappa, eps) in [
        (IsmcMode::Smc, 100.0, 0.005),
        (IsmcMode::Smc, 60.0, 0.003),
        (IsmcMode::Pid, 50.0, 0.005),
    ] {
        let (_, fwd, _) = gradients(mode, kappa, eps);
        let inside = |run: &Run, eps: f64| {
            run.trace
                .sliding
                .iter()
                .map(|s| mode == IsmcMode::Pid || s.abs() <= eps)
                .collect::<Vec<_>>()
        };
        let nominal = inside(&run_at(mode, kappa, eps), eps);
        let fd = |dk: f64, de: f64| -> Vec<f64> {
            let (p, m) = (
                run_at(mode, kappa + dk, eps + de),
                run_at(mode, kappa - dk, eps - de),
            );
            // Away from switching instants: no sample changes side of the boundary layer.
            assert_eq!(
                inside(&p, eps + de),
                nominal,
                "{mode:?} κ={kappa} ε={eps}: a switching instant moved, pick another point"
            );
            assert_eq!(
                inside(&m, eps - de),
                nominal,
                "{mode:?} κ={kappa} ε={eps}: a switching instant moved, pick another point"
            );
            let h = if dk != 0.0 { dk } else { de };
            p.window_error()
                .iter()
                .zip(m.window_error())
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect()
        };
        // Steps of 1e-5 relative: over 1e-8..1e-4 the mismatch falls as 1/h (rounding in the
        // simulated error, whose plant states are large).
        let (fk, fe) = (fd(kappa * 1e-5, 0.0), fd(0.0, eps * 1e-5));
        let (dk, de) = (rel_diff(&fwd.de_dkappa, &fk), rel_diff(&fwd.de_deps, &fe));
        assert!(
            dk < 1e-4 && de < 1e-4,
            "{mode:?} κ={kappa} ε={eps}: ∂e/∂κ {dk:e}, ∂e/∂ε {de:e}"
        );
    }
}

#[test]
fn pd_mode_has_no_gain_sensitivity() {
    let (_, fwd, _) = gradients(IsmcMode::Pd, 100.0, 0.005);
    assert!(fwd.de_dkappa.iter().chain(&fwd.de_deps).all(|g| *g == 0.0));
}
