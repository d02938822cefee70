//! ns per step of the seed-002 laws (PFVSTA and its baselines, printed Fig. 6 gains, 10 kHz)
//! beside the ISMC step of seed 000 (SMC, κ = 100, ε = 0.005, δ = 3, backward difference),
//! all measured in this run, with the ratio to ISMC.

#[path = "common/ratio.rs"]
mod ratio;

use std::hint::black_box;

use control::any_law::IsmcSpec;
use control::ismc::{Derivative, IsmcMode};
use control::law::{Law, Setpoint};
use control::models::{seed000, seed002};
use criterion::{Criterion, criterion_group, criterion_main};

const ISMC: &str = "ISMC";

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("sta_step");
    let sp = Setpoint {
        position_m: 0.02,
        velocity_mps: 0.12,
        accel_mps2: 10.0,
    };
    let mut run = |name: &str, law: &mut dyn Law| {
        let mut y = 0.02;
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                ratio::timed(name, iters, || {
                    y += 1e-9;
                    black_box(law.step(black_box(&sp), black_box(y)));
                })
            })
        });
    };
    let model = seed000();
    let ismc = IsmcSpec {
        mode: IsmcMode::Smc,
        kappa: 100.0,
        eps: 0.005,
        ff_delay: 3,
        derivative: Derivative::Backward,
    };
    run(ISMC, &mut ismc.build(&model).unwrap());
    let seed = seed002();
    let names: Vec<&String> = seed.fig6_printed.keys().collect();
    for name in &names {
        run(
            name,
            &mut seed.fig6_printed[*name].build(1e-4, None).unwrap(),
        );
    }
    group.finish();

    let Some(base) = ratio::best_ns(ISMC) else {
        return;
    };
    println!("\n{:<8} {:>8} {:>10}", "law", "ns/step", "vs ISMC");
    for name in std::iter::once(ISMC).chain(names.iter().map(|n| n.as_str())) {
        if let Some(ns) = ratio::best_ns(name) {
            println!("{name:<8} {ns:>8.1} {:>10.2}", ns / base);
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
