//! The zero-order hold with a fractional input delay (issue 12): d = 0 is today's model bit for
//! bit, d = T a one-sample input delay, and every d in between the continuous-time stage as a
//! fine-step simulation (1000 exact sub-steps per period) sees it, for both stages.

#[path = "common/alloc_counter.rs"]
mod alloc_counter;

use control::lti::{ContinuousSs, DelayedZoh, DiscreteSs, with_input_delay};
use control::models::{seed000, seed002};
use control::stage::{
    DelayedInput, DelayedInputPlant, Disturbance, LinearPlant, Plant, Stage, StageConfig, Step,
};
use nalgebra::{DMatrix, DVector};

const SUB_STEPS: usize = 1000;

/// A deterministic sequence in [0, 1) (a plain LCG: the test needs variety, not statistics).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The continuous-time stage stepped in `SUB_STEPS` exact ZOH sub-steps per period.
struct FineStep {
    phi: DMatrix<f64>,
    g: DVector<f64>,
    sys: ContinuousSs,
    x: DVector<f64>,
}

impl FineStep {
    fn new(sys: ContinuousSs, period_s: f64) -> Self {
        let sub = sys.zoh(period_s / SUB_STEPS as f64).unwrap();
        let n = sub.order();
        Self {
            phi: sub.a,
            g: sub.b,
            sys,
            x: DVector::zeros(n),
        }
    }

    fn position_m(&self) -> f64 {
        (&self.sys.c * &self.x)[0]
    }

    /// One period: `previous_n` for the first `held` sub-steps, `force_n` after.
    fn period(&mut self, previous_n: f64, force_n: f64, held: usize) {
        for i in 0..SUB_STEPS {
            let u = if i < held { previous_n } else { force_n };
            self.x = &self.phi * &self.x + &self.g * u;
        }
    }
}

fn config(extra_delay: usize, noise_std_m: f64) -> StageConfig {
    StageConfig {
        disturbance: Disturbance {
            force_n: Step::constant(-20.0),
            output_m: Step {
                at_s: 0.01,
                value: 1e-6,
            },
        },
        noise_std_m,
        noise_seed: 7,
        extra_delay,
        t0_s: 0.0,
    }
}

/// A force that moves the stage about: a slow swing plus a random part, N.
fn force(k: usize, rng: &mut Lcg) -> f64 {
    300.0 * (k as f64 * 0.05).sin() + 100.0 * (rng.next() - 0.5)
}

/// Runs the stage with `apply_delayed` at delays on the sub-step grid (every one of
/// 0, 1, …, 1000 sub-steps, then random ones) beside the fine-step simulation, and returns the
/// worst position and state differences relative to the largest |value| of each.
fn worst_against_fine_step<const N: usize>(
    mut stage: Stage<DelayedInputPlant<N>>,
    continuous: ContinuousSs,
    period_s: f64,
) -> (f64, f64) {
    let mut fine = FineStep::new(continuous, period_s);
    let mut rng = Lcg(42);
    let (mut previous, mut worst_y, mut peak_y) = (0.0, 0.0f64, 0.0f64);
    let mut worst_x = [0.0f64; N];
    let mut peak_x = [0.0f64; N];
    for k in 0..1500 {
        let y = stage.measure().position_m;
        let y_fine = fine.position_m();
        worst_y = worst_y.max((y - y_fine).abs());
        peak_y = peak_y.max(y_fine.abs());
        let x = stage.plant().sampled().state();
        for i in 0..N {
            worst_x[i] = worst_x[i].max((x[i] - fine.x[i]).abs());
            peak_x[i] = peak_x[i].max(fine.x[i].abs());
        }
        let held = if k <= SUB_STEPS {
            k
        } else {
            (rng.next() * (SUB_STEPS + 1) as f64) as usize
        };
        let u = force(k, &mut rng);
        stage.apply_delayed(u, held as f64 * period_s / SUB_STEPS as f64);
        // The stage's disturbance is on from t = −∞, and the fine step gets it on both parts.
        fine.period(previous - 20.0, u - 20.0, held);
        previous = u;
    }
    let state = (0..N)
        .filter(|&i| peak_x[i] > 0.0)
        .map(|i| worst_x[i] / peak_x[i])
        .fold(0.0, f64::max);
    (worst_y / peak_y, state)
}

#[test]
fn wafer_stage_between_samples_matches_a_fine_step_simulation_to_1e_9() {
    let m = seed000();
    let t = m.period_s();
    let continuous = ContinuousSs::from_zoh(&m.plant()).unwrap();
    let stage = Stage::new(m.delayed_plant().unwrap(), t, config(0, 0.0));
    let (y, x) = worst_against_fine_step(stage, continuous, t);
    eprintln!("seed 000: position {y:e}, state {x:e} (relative)");
    assert!(y < 1e-9 && x < 1e-9, "position {y:e}, state {x:e}");
}

#[test]
fn linear_motor_between_samples_matches_a_fine_step_simulation_to_1e_9() {
    let s = seed002();
    let t = 1e-4;
    let stage = Stage::new(s.delayed_plant(t).unwrap(), t, config(0, 0.0));
    let (y, x) = worst_against_fine_step(stage, s.continuous().unwrap(), t);
    eprintln!("seed 002: position {y:e}, state {x:e} (relative)");
    assert!(y < 1e-9 && x < 1e-9, "position {y:e}, state {x:e}");
}

/// Runs `a` with `apply_delayed(u, delay_s)` and `b` with `apply(u)` and asserts every
/// sample (true and measured position) is the same bit for bit.
fn assert_same_bits<P: DelayedInput, Q: Plant>(mut a: Stage<P>, mut b: Stage<Q>, delay_s: f64) {
    let mut rng = Lcg(3);
    for k in 0..3000 {
        let (ma, mb) = (a.measure(), b.measure());
        assert_eq!(ma, mb, "sample {k}");
        let u = force(k, &mut rng);
        a.apply_delayed(u, delay_s);
        b.apply(u);
    }
}

#[test]
fn zero_delay_is_apply_bit_for_bit() {
    let m = seed000();
    let t = m.period_s();
    for extra in [0, 2] {
        let delayed = Stage::new(m.delayed_plant().unwrap(), t, config(extra, 1e-9));
        let plain = Stage::new(
            LinearPlant::new(m.plant_fixed().unwrap()),
            t,
            config(extra, 1e-9),
        );
        assert_same_bits(delayed, plain, 0.0);
        let s = seed002();
        let delayed = Stage::new(s.delayed_plant(1e-4).unwrap(), 1e-4, config(extra, 1e-9));
        let plain = Stage::new(s.plant(1e-4).unwrap(), 1e-4, config(extra, 1e-9));
        assert_same_bits(delayed, plain, 0.0);
    }
}

#[test]
fn a_whole_period_of_delay_is_one_more_sample_of_input_delay() {
    let m = seed000();
    let t = m.period_s();
    let s = seed002();
    // A command later than its period is held back the whole period too.
    for delay in [t, 1.5 * t] {
        let delayed = Stage::new(m.delayed_plant().unwrap(), t, config(1, 1e-9));
        let plain = Stage::new(
            LinearPlant::new(m.plant_fixed().unwrap()),
            t,
            config(2, 1e-9),
        );
        assert_same_bits(delayed, plain, delay);
        let tm = 1e-4;
        let delayed = Stage::new(s.delayed_plant(tm).unwrap(), tm, config(0, 1e-9));
        let plain = Stage::new(s.plant(tm).unwrap(), tm, config(1, 1e-9));
        assert_same_bits(delayed, plain, delay / t * tm);
    }
}

#[test]
fn the_analysis_system_and_the_real_time_table_agree() {
    let m = seed000();
    let p = m.plant();
    let hold = DelayedZoh::from_discrete(&m.plant_fixed().unwrap()).unwrap();
    let thetas = [0.001, 0.1, 0.25, 0.5, 0.77, 0.999];
    let exact: Vec<DiscreteSs> = thetas
        .iter()
        .map(|theta| with_input_delay(&p, theta * m.period_s()).unwrap())
        .collect();
    // Each component against the largest it gets (a component can pass through 0).
    let scale: Vec<f64> = (0..8)
        .map(|i| {
            exact
                .iter()
                .map(|s| s.b[i].abs().max(s.a[(i, 8)].abs()))
                .fold(0.0, f64::max)
        })
        .collect();
    for (theta, sys) in thetas.iter().zip(&exact) {
        let (g0, g1) = hold.input_columns(*theta);
        for i in 0..8 {
            let (b0, b1) = (sys.b[i], sys.a[(i, 8)]);
            assert!(
                (g0[i] - b0).abs() <= 1e-12 * scale[i] && (g1[i] - b1).abs() <= 1e-12 * scale[i],
                "θ = {theta}, component {i}: Γ0 {} vs {b0}, Γ1 {} vs {b1}",
                g0[i],
                g1[i]
            );
        }
    }
    assert_eq!(with_input_delay(&p, 0.0).unwrap(), p);
    assert!(with_input_delay(&p, 1.01 * m.period_s()).is_err());
}

#[test]
fn d2c_of_the_wafer_stage_re_exponentiates_to_its_model() {
    // The plant has a double pole at z = 1 (a Jordan block), the augmented matrix a triple one.
    let m = seed000();
    let p = m.plant();
    let back = ContinuousSs::from_zoh(&p)
        .unwrap()
        .zoh(m.period_s())
        .unwrap();
    let rel = ((&back.a - &p.a).lp_norm(1) + (&back.b - &p.b).lp_norm(1))
        / (p.a.lp_norm(1) + p.b.lp_norm(1));
    assert!(rel < 1e-12, "normwise {rel:e}");
    // Entry by entry too: the position lives in the entries of size 1e-11 to 1e-13.
    for (got, want) in back
        .a
        .iter()
        .chain(back.b.iter())
        .zip(p.a.iter().chain(p.b.iter()))
    {
        if *want != 0.0 {
            assert!(
                (got - want).abs() < 1e-12 * want.abs(),
                "{got:e} vs {want:e}"
            );
        }
    }
}

#[test]
fn d2c_recovers_the_linear_motor_from_its_zoh() {
    let s = seed002();
    let c = s.continuous().unwrap();
    let back = ContinuousSs::from_zoh(&c.zoh(1e-4).unwrap()).unwrap();
    let scale = c.a.lp_norm(1) + c.b.lp_norm(1);
    let err = (&back.a - &c.a).lp_norm(1) + (&back.b - &c.b).lp_norm(1);
    assert!(err < 1e-11 * scale, "{err:e} of {scale:e}");
}

#[test]
fn a_model_with_a_pole_on_the_negative_real_axis_has_no_continuous_equivalent() {
    let sys = DiscreteSs::biquad([0.0, 1.0, 0.0, 1.0, 0.0, -0.25], 1e-3).unwrap(); // poles ±0.5
    let err = ContinuousSs::from_zoh(&sys).unwrap_err();
    assert!(err.0.contains("negative real axis"), "{err}");
    assert!(DelayedInputPlant::<2>::new((&sys).try_into().unwrap()).is_err());
}

#[test]
fn a_delayed_step_allocates_nothing() {
    let m = seed000();
    let t = m.period_s();
    let mut stage = Stage::new(m.delayed_plant().unwrap(), t, config(3, 1e-9));
    let mut rng = Lcg(9);
    let n = alloc_counter::allocations_during(|| {
        for k in 0..20_000 {
            let y = stage.measure().measured_m;
            stage.apply_delayed(force(k, &mut rng) - 1e3 * y, rng.next() * 1.2 * t);
        }
    });
    assert_eq!(n, 0);
}
