//! Gauss-Newton updates on problems whose answer is known, and the tuner's accept/reject logic.

use control::ismc::IsmcGains;
use control::ismc::gradient::ErrorGradients;
use control::ismc::self_tuning::{GainBounds, SelfTuner, StepKind, TunerConfig, Verdict, update};

/// e(p) = e0 + P (p − p0) exactly, so the least-squares optimum is known.
struct Linear {
    e0: Vec<f64>,
    pk: Vec<f64>,
    pe: Vec<f64>,
    p0: [f64; 2],
}

impl Linear {
    fn new() -> Self {
        let n = 200;
        let t = |i: usize| i as f64 / n as f64;
        Self {
            e0: (0..n).map(|i| 1e-6 * (1.0 + (7.0 * t(i)).sin())).collect(),
            pk: (0..n).map(|i| -1e-8 * (1.0 + t(i))).collect(),
            pe: (0..n).map(|i| 2e-4 * (3.0 * t(i)).cos()).collect(),
            p0: [100.0, 0.005],
        }
    }

    fn error(&self, g: IsmcGains) -> Vec<f64> {
        (0..self.e0.len())
            .map(|i| {
                self.e0[i]
                    + self.pk[i] * (g.kappa() - self.p0[0])
                    + self.pe[i] * (g.eps() - self.p0[1])
            })
            .collect()
    }

    fn grads(&self) -> ErrorGradients {
        ErrorGradients {
            de_dkappa: self.pk.clone(),
            de_deps: self.pe.clone(),
        }
    }

    fn cost(&self, g: IsmcGains) -> f64 {
        self.error(g).iter().map(|e| e * e).sum()
    }
}

fn wide_open() -> TunerConfig {
    TunerConfig {
        beta: 1.0,
        max_relative_step: f64::INFINITY,
        bounds: GainBounds {
            kappa_min: 0.0,
            kappa_max: 1e6,
            eps_min: 1e-9,
            eps_max: 1e3,
            max_kappa_over_eps: None,
        },
        ..TunerConfig::default()
    }
}

#[test]
fn full_gauss_newton_step_lands_on_the_least_squares_optimum() {
    let lin = Linear::new();
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let up = update(g0, &lin.error(g0), &lin.grads(), 1.0, &wide_open());
    assert_eq!(up.kind, StepKind::GaussNewton);
    // At the optimum the residual is orthogonal to both gradient columns.
    let r = lin.error(up.gains);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let norm = |a: &[f64]| dot(a, a).sqrt();
    assert!(dot(&r, &lin.pk).abs() < 1e-9 * norm(&r) * norm(&lin.pk));
    assert!(dot(&r, &lin.pe).abs() < 1e-9 * norm(&r) * norm(&lin.pe));
    assert!(lin.cost(up.gains) < lin.cost(g0));
}

#[test]
fn damped_step_goes_downhill_by_beta_of_the_way() {
    let lin = Linear::new();
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let full = update(g0, &lin.error(g0), &lin.grads(), 1.0, &wide_open()).gains;
    let damped = update(g0, &lin.error(g0), &lin.grads(), 0.4, &wide_open()).gains;
    assert!(
        (damped.kappa() - (g0.kappa() + 0.4 * (full.kappa() - g0.kappa()))).abs()
            < 1e-9 * full.kappa().abs().max(1.0)
    );
    assert!((damped.eps() - (g0.eps() + 0.4 * (full.eps() - g0.eps()))).abs() < 1e-12);
    assert!(
        lin.cost(damped) < lin.cost(g0),
        "the corrected (24) must not step uphill"
    );
}

#[test]
fn parallel_gradients_fall_back_to_levenberg_marquardt() {
    // Only κ/ε matters: ∂e/∂ε = −(κ/ε)·∂e/∂κ, the columns are parallel and PᵀP singular.
    let lin = Linear::new();
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let grads = ErrorGradients {
        de_dkappa: lin.pk.clone(),
        de_deps: lin.pk.iter().map(|x| -x * 100.0 / 0.005).collect(),
    };
    let up = update(g0, &lin.error(g0), &grads, 0.4, &TunerConfig::default());
    assert_eq!(up.kind, StepKind::LevenbergMarquardt);
    assert!(up.gains.kappa().is_finite() && up.gains.eps().is_finite());
    assert_ne!(up.gains, g0);
}

#[test]
fn steps_stay_inside_the_bounds_and_hold_the_bound_coordinate() {
    let lin = Linear::new();
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let bounds = GainBounds {
        kappa_min: 0.0,
        kappa_max: 101.0,
        eps_min: 0.001,
        eps_max: 0.02,
        max_kappa_over_eps: None,
    };
    let cfg = TunerConfig {
        bounds,
        ..wide_open()
    };
    let free = update(g0, &lin.error(g0), &lin.grads(), 1.0, &wide_open()).gains;
    assert!(
        free.kappa() > 101.0,
        "the test needs an unconstrained optimum past the bound: {free:?}"
    );
    let up = update(g0, &lin.error(g0), &lin.grads(), 1.0, &cfg).gains;
    assert_eq!(up.kappa(), 101.0);
    // ε is the 1-D least-squares optimum with κ held at the bound.
    let better = |de: f64| {
        lin.cost(IsmcGains::new(up.kappa(), up.eps() + de).expect("gains")) >= lin.cost(up)
    };
    assert!(better(1e-6) && better(-1e-6));
}

#[test]
fn a_worse_experiment_is_rejected_and_beta_halved_from_the_best() {
    let lin = Linear::new();
    let mut tuner = SelfTuner::new(TunerConfig {
        beta: 0.5,
        max_relative_step: f64::INFINITY,
        ..wide_open()
    });
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let first = tuner.observe(g0, &lin.error(g0), lin.grads());
    assert_eq!(first.verdict, Verdict::Accepted);
    // Pretend the proposed experiment came out worse than the first.
    let worse: Vec<f64> = lin.error(g0).iter().map(|e| 2.0 * e).collect();
    let second = tuner.observe(first.next, &worse, lin.grads());
    assert_eq!(second.verdict, Verdict::Rejected);
    assert_eq!(second.beta, 0.25);
    assert_eq!(tuner.best().unwrap().0, g0);
    // Half the step from the same best point.
    assert!(
        ((second.next.kappa() - g0.kappa()) - 0.5 * (first.next.kappa() - g0.kappa())).abs() < 1e-9
    );
}

#[test]
fn gains_past_the_kappa_over_eps_limit_are_projected_onto_it_keeping_kappa() {
    let b = GainBounds {
        max_kappa_over_eps: Some(20_000.0),
        ..GainBounds::default()
    };
    let g = b.project(150.0, 0.001);
    assert_eq!(g.kappa(), 150.0);
    assert!((g.eps() - 0.0075).abs() < 1e-15, "{g:?}");
    let g = b.project(100.0, 0.01);
    assert_eq!((g.kappa(), g.eps()), (100.0, 0.01));
    // Where ε cannot rise far enough, κ comes down to the limit.
    let b = GainBounds {
        max_kappa_over_eps: Some(5.0),
        ..GainBounds::default()
    };
    let g = b.project(150.0, 0.001);
    assert_eq!(g.eps(), 0.02);
    assert!((g.kappa() - 0.1).abs() < 1e-12, "{g:?}");
}

#[test]
fn a_rejected_point_on_a_bound_is_not_proposed_again() {
    let lin = Linear::new();
    let cfg = TunerConfig {
        beta: 0.5,
        max_relative_step: f64::INFINITY,
        bounds: GainBounds {
            kappa_min: 1.0,
            kappa_max: 101.0,
            eps_min: 1e-4,
            eps_max: 0.02,
            max_kappa_over_eps: Some(20_000.0),
        },
        ..wide_open()
    };
    let g0 = IsmcGains::new(100.0, 0.005).expect("gains");
    let (e0, grads) = (lin.error(g0), lin.grads());
    // The step from g0 leaves the box at κ = 101 and past the κ/ε limit, for β and for
    // β/2: both are projected onto the same corner.
    let corner = IsmcGains::new(101.0, 101.0 / 20_000.0).expect("gains");
    for beta in [0.5, 0.25] {
        assert_eq!(
            update(g0, &e0, &grads, beta, &cfg).gains,
            corner,
            "the test needs β = {beta} projected onto the corner"
        );
    }
    let mut tuner = SelfTuner::new(cfg);
    let first = tuner.observe(g0, &e0, grads.clone());
    assert_eq!(first.next, corner);
    // The stage is not the model: the corner is worse.
    let worse: Vec<f64> = e0.iter().map(|e| 2.0 * e).collect();
    let second = tuner.observe(corner, &worse, lin.grads());
    assert_eq!(second.verdict, Verdict::Rejected);
    assert_ne!(second.next, corner, "β {}", second.beta);
    assert!(second.beta < 0.25, "β {}", second.beta);
    assert_eq!(tuner.best().unwrap().0, g0);
}
