//! Closed-loop identification of the seed-000 stage in simulation: the ISMC loop at rest with
//! the constant f_d and 1 nm sensor noise, a multisine added to the command, the FRF estimated
//! and the seed-000 structure fitted; the tolerances against the truth, on the shipped
//! stage and on a perturbed one (mass +15 %, first resonance −10 %).

use control::any_law::IsmcSpec;
use control::ident::frf::TRANSIENT_PERIODS;
use control::ident::{FitOptions, Frf, Multisine, MultisineSpec, StageFit, StageParams};
use control::ismc::stability::kappa_over_eps_limit;
use control::ismc::{Derivative, IsmcMode};
use control::law::{Law, Setpoint};
use control::lti::FixedSs;
use control::models::{SEED000_JSON, StageModelFile, seed000};
use control::stage::{Disturbance, LinearPlant, Stage, StageConfig, Step};

const T: f64 = 1.0 / 5000.0;

struct Identified {
    frf: Frf,
    fit: StageFit,
    crest: f64,
}

fn spec() -> MultisineSpec {
    MultisineSpec {
        period_samples: 2500,
        f_lo_hz: 4.0,
        f_hi_hz: 1500.0,
        peak_n: 20.0,
        phases: control::ident::Phases::Random,
        seed: 16,
    }
}

fn identify(truth: &StageParams, periods: usize) -> Identified {
    let model = seed000();
    let mut law = IsmcSpec {
        mode: IsmcMode::Smc,
        kappa: 40.0,
        eps: 0.02,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    }
    .build(&model)
    .expect("law");
    let plant = LinearPlant::new(FixedSs::<8>::try_from(&truth.plant(T)).expect("8 states"));
    let mut stage = Stage::new(
        plant,
        T,
        StageConfig {
            disturbance: Disturbance {
                force_n: Step::constant(-20.0),
                output_m: Step::default(),
            },
            noise_std_m: 1e-9,
            noise_seed: 5000,
            extra_delay: truth.delay_samples,
            t0_s: 0.0,
        },
    );
    let hold = Setpoint::hold(0.0);
    for _ in 0..5000 {
        let m = stage.measure();
        let out = law.step(&hold, m.measured_m);
        stage.apply(out.u_n);
    }
    let ms = Multisine::new(spec(), T).expect("multisine");
    let (lines, crest) = (ms.lines().to_vec(), ms.crest_factor());
    let mut player = ms.into_player(TRANSIENT_PERIODS + periods);
    let (mut r, mut u, mut y) = (Vec::new(), Vec::new(), Vec::new());
    while !player.finished() {
        let m = stage.measure();
        let exc = player.next_n();
        let out = law.step(&hold, m.measured_m);
        let cmd = out.u_n + exc;
        stage.apply(cmd);
        r.push(exc);
        u.push(cmd);
        y.push(m.measured_m);
    }
    let frf =
        control::ident::estimate_frf(&r, &u, &y, 2500, &lines, TRANSIENT_PERIODS, T).expect("frf");
    let fit = control::ident::fit_stage(&frf, &StageParams::seed000(), &FitOptions::default())
        .expect("fit");
    Identified { frf, fit, crest }
}

fn limit_of(params: &StageParams) -> f64 {
    let text = params
        .model_file_json(SEED000_JSON, serde_json::json!({}))
        .expect("model file");
    let file = StageModelFile::from_json(&text).expect("loads");
    kappa_over_eps_limit(&file, Derivative::Bdf2, 0.0)
        .expect("limit")
        .expect("stable range")
}

fn check_against(truth: &StageParams, id: &Identified, what: &str) {
    let (frf, fit) = (&id.frf, &id.fit);
    let band = frf.coherent_band(0.9).expect("a coherent band");
    let h = truth.response(&frf.f_hz, T);
    let (mut worst_db, mut worst_deg, mut n) = (0.0f64, 0.0f64, 0);
    for ((f, p), h) in frf.f_hz.iter().zip(&frf.p).zip(&h) {
        if *f < band.0 || *f > band.1 {
            continue;
        }
        let ratio = p / h;
        worst_db = worst_db.max((20.0 * ratio.norm().log10()).abs());
        worst_deg = worst_deg.max(ratio.arg().to_degrees().abs());
        n += 1;
    }
    let p = &fit.params;
    let rel = |a: f64, b: f64| a / b - 1.0;
    let (lim_fit, lim_true) = (limit_of(p), limit_of(truth));
    eprintln!(
        "{what}: crest {:.2}, coherence > 0.9 from {:.0} to {:.0} Hz ({n} of {} lines); \
         measured vs truth worst {worst_db:.3} dB {worst_deg:.3} deg",
        id.crest,
        band.0,
        band.1,
        frf.f_hz.len(),
    );
    eprintln!(
        "{what}: m {:.3} ({:+.3} %), f1 {:.3} ({:+.3} %), z1 {:.4}/{:.4}, f2 {:.3} ({:+.3} %), z2 {:.4}/{:.4}, \
         fa {:.3}/{:.3}, za {:.4}/{:.4}, fd {:.1},{:.1} / {:.1},{:.1}, delay {}, cost/dof {:.3}, its {}, rel std m {:.2e} f1 {:.2e} f2 {:.2e}",
        p.mass_kg,
        100.0 * rel(p.mass_kg, truth.mass_kg),
        p.f1_hz,
        100.0 * rel(p.f1_hz, truth.f1_hz),
        p.z1,
        truth.z1,
        p.f2_hz,
        100.0 * rel(p.f2_hz, truth.f2_hz),
        p.z2,
        truth.z2,
        p.fa_hz,
        truth.fa_hz,
        p.za,
        truth.za,
        p.fd1_hz,
        p.fd2_hz,
        truth.fd1_hz,
        truth.fd2_hz,
        p.delay_samples,
        fit.cost / fit.dof as f64,
        fit.iterations,
        fit.rel_std[0],
        fit.rel_std[3],
        fit.rel_std[5],
    );
    eprintln!(
        "{what}: kappa/eps limit fitted {lim_fit:.1}, truth {lim_true:.1} ({:+.3} %)",
        100.0 * rel(lim_fit, lim_true)
    );
    for b in &fit.bands {
        eprintln!(
            "{what}:   {:7.1}-{:7.1} Hz {:4} lines rms {:.3} dB {:.3} deg, max {:.3} dB {:.3} deg, chi2/line {:.2}",
            b.f_lo_hz,
            b.f_hi_hz,
            b.lines,
            b.rms_db,
            b.rms_deg,
            b.max_abs_db,
            b.max_abs_deg,
            b.normalised
        );
    }
    assert!(n > 0);
    assert!(worst_db < 1.0, "{what}: {worst_db} dB");
    assert!(worst_deg < 5.0, "{what}: {worst_deg} deg");
    assert!(rel(p.mass_kg, truth.mass_kg).abs() < 0.02, "{what}: mass");
    assert!(rel(p.f1_hz, truth.f1_hz).abs() < 0.01, "{what}: f1");
    assert!(rel(p.f2_hz, truth.f2_hz).abs() < 0.01, "{what}: f2");
    assert!(
        rel(lim_fit, lim_true).abs() < 0.05,
        "{what}: kappa/eps limit"
    );
}

#[test]
fn closed_loop_identification_of_the_shipped_stage_meets_the_tolerances() {
    let truth = StageParams::seed000();
    let id = identify(&truth, periods());
    check_against(&truth, &id, "nominal");
}

#[test]
fn closed_loop_identification_follows_a_perturbed_stage() {
    let mut truth = StageParams::seed000();
    truth.mass_kg *= 1.15;
    truth.f1_hz *= 0.9;
    let id = identify(&truth, periods());
    check_against(&truth, &id, "perturbed");
    // The shipped model is not within the tolerances of this stage: the test is not vacuous.
    let shipped = StageParams::seed000();
    assert!((shipped.mass_kg / truth.mass_kg - 1.0).abs() > 0.1);
}

/// Periods averaged. At the edge of the band where the single-period coherence is 0.9 the
/// noise on a line of one period is 1/3 of its signal; the average of P periods has
/// sqrt(0.11 / (2P)) rad of phase error (1σ), and the largest over ~400 lines is about 3σ:
/// 5° needs P ≳ 60.
fn periods() -> usize {
    std::env::var("IDENT_PERIODS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(64)
}
