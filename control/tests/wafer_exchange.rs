//! What the Fig. 6 reproduction shows, pinned: the static error of PD, its removal by the
//! integrating modes, and the instability of PID mode with the paper's gains when σ uses
//! the plain backward difference.

use control::any_law::IsmcSpec;
use control::ismc::wafer_exchange::{Run, WaferExchange};
use control::ismc::{Derivative, IsmcMode};
use control::models::seed000;

fn run(mode: IsmcMode, derivative: Derivative) -> Run {
    let model = seed000();
    let spec = IsmcSpec {
        mode,
        kappa: 100.0,
        eps: 0.005,
        ff_delay: 3,
        derivative,
    };
    WaferExchange::default().run(&model, &mut spec.build(&model).unwrap())
}

#[test]
fn pd_leaves_the_static_error_f_d_over_kp() {
    let (kp, _) = seed000().pd_gains();
    let exp = WaferExchange::default();
    let want = -exp.force_disturbance_n / kp; // f_d < 0 holds the stage short of the target
    let r = run(IsmcMode::Pd, Derivative::Bdf2);
    assert!(
        (r.final_error_m() - want).abs() < 0.01 * want,
        "{} vs {want}",
        r.final_error_m()
    );
    assert_eq!(r.overshoot_m(), 0.0);
}

#[test]
fn pid_and_smc_remove_the_static_error() {
    for mode in [IsmcMode::Pid, IsmcMode::Smc] {
        let r = run(mode, Derivative::Bdf2);
        assert!(
            r.final_error_m().abs() < 1e-7,
            "{mode:?}: {}",
            r.final_error_m()
        );
        assert!(
            r.cost() < 0.2 * run(IsmcMode::Pd, Derivative::Bdf2).cost(),
            "{mode:?}"
        );
    }
}

#[test]
fn pid_at_the_papers_gains_diverges_with_the_backward_difference() {
    // κ/ε = 2e4 is past the 18.6e3 N·s/m limit of that discretisation; SMC stays bounded
    // because σ leaves the boundary layer and the saturation caps u_smc at κ.
    assert!(run(IsmcMode::Pid, Derivative::Backward).overshoot_m() > 1e-3);
    let smc = run(IsmcMode::Smc, Derivative::Backward);
    assert!(smc.window_error().iter().all(|e| e.abs() < 1e-4));
}
