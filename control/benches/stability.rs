//! What the daemon pays at config load for the κ/ε limit, and what the emulator pays per step
//! for the delayed hold, each beside a baseline of the same run:
//! - `kappa_over_eps_limit` (d = 0 and 100 µs) beside one eigenvalue decomposition of the
//!   19-state boundary-layer loop (the ratio is how many decompositions one limit costs);
//! - `Stage::apply_delayed` beside `Stage::apply`, for both stages.
//!
//! Then the table of limits for the command delays of issue 12 (0, 20, 50, 100, 200 µs).
//!
//! `cargo bench -p control --bench stability`

use std::hint::black_box;
use std::time::Instant;

use control::ismc::Derivative;
use control::ismc::stability::{boundary_layer_loop, kappa_over_eps_limit};
use control::models::{seed000, seed002};
use control::stage::{Stage, StageConfig};

/// Median seconds per call of `f` over `reps` timed batches of `batch` calls.
fn median_s(reps: usize, batch: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            for _ in 0..batch {
                f();
            }
            s.elapsed().as_secs_f64() / batch as f64
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn main() {
    let m = seed000();
    let forms = [
        ("backward", Derivative::Backward),
        ("bdf2", Derivative::Bdf2),
    ];
    let lp = boundary_layer_loop(
        &m.plant(),
        &m.controller(),
        m.mass_kg(),
        Derivative::Bdf2,
        2e4,
    )
    .expect("the loop");
    let eig = median_s(21, 20, || {
        black_box(lp.spectral_radius());
    });
    println!("{:<44} {:>12} {:>8}", "what", "time", "ratio");
    println!(
        "{:<44} {:>9.1} µs {:>8}",
        "spectral radius, 19-state loop (baseline)",
        eig * 1e6,
        "1"
    );
    for (name, form) in forms {
        for d in [0.0, 100e-6] {
            let s = median_s(7, 1, || {
                black_box(kappa_over_eps_limit(&m, form, d).expect("limit"));
            });
            let what = format!("kappa_over_eps_limit {name}, d = {:.0} µs", d * 1e6);
            println!("{what:<44} {:>9.2} ms {:>8.0}", s * 1e3, s / eig);
        }
    }

    let steps = 100_000;
    let per_step = |f: &mut dyn FnMut(f64)| {
        median_s(9, 1, || {
            for k in 0..steps {
                f(black_box((k as f64 * 1e-3).sin()));
            }
        }) / steps as f64
    };
    let t = m.period_s();
    let mut plain = Stage::new(
        control::stage::LinearPlant::new(m.plant_fixed().expect("plant")),
        t,
        StageConfig::default(),
    );
    let mut delayed = Stage::new(m.delayed_plant().expect("plant"), t, StageConfig::default());
    let a = per_step(&mut |u| plain.apply(u));
    let b = per_step(&mut |u| delayed.apply_delayed(u, 0.37 * t));
    println!(
        "{:<44} {:>9.1} ns {:>8}",
        "seed 000 Stage::apply (baseline)",
        a * 1e9,
        "1"
    );
    println!(
        "{:<44} {:>9.1} ns {:>8.2}",
        "seed 000 Stage::apply_delayed",
        b * 1e9,
        b / a
    );
    let s2 = seed002();
    let tm = 1e-4;
    let mut plain = Stage::new(s2.plant(tm).expect("plant"), tm, StageConfig::default());
    let mut delayed = Stage::new(
        s2.delayed_plant(tm).expect("plant"),
        tm,
        StageConfig::default(),
    );
    let a = per_step(&mut |u| plain.apply(u));
    let b = per_step(&mut |u| delayed.apply_delayed(u, 0.37 * tm));
    println!(
        "{:<44} {:>9.1} ns {:>8}",
        "seed 002 Stage::apply (baseline)",
        a * 1e9,
        "1"
    );
    println!(
        "{:<44} {:>9.1} ns {:>8.2}",
        "seed 002 Stage::apply_delayed",
        b * 1e9,
        b / a
    );

    println!("\nκ/ε limit (N·s/m) with the command d after the sample, seed 000 at 5 kHz");
    print!("{:<10}", "d (µs)");
    let delays = [0.0, 20e-6, 50e-6, 100e-6, 200e-6];
    for d in delays {
        print!("{:>12.0}", d * 1e6);
    }
    println!();
    for (name, form) in forms {
        print!("{name:<10}");
        for d in delays {
            let l = kappa_over_eps_limit(&m, form, d).expect("limit");
            print!("{:>12.2}", l.unwrap_or(f64::NAN));
        }
        println!();
    }
}
