//! ns per ISMC step beside a bare 8th-order state-space update (the plant model's), both in
//! this run, and their ratio: the law's cost over the floor of the matrix-vector product.

use std::hint::black_box;

use control::any_law::IsmcSpec;
use control::ismc::{Derivative, IsmcMode};
use control::law::{Law, Setpoint};
use control::models::seed000;
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::SVector;

fn bench(c: &mut Criterion) {
    let model = seed000();
    let plant = model.plant_fixed().unwrap();
    let mut group = c.benchmark_group("step");

    let mut x = SVector::<f64, 8>::zeros();
    let mut u = 0.0;
    group.bench_function("bare 8th-order state-space update", |b| {
        b.iter(|| {
            u += 1e-3;
            black_box(plant.step(&mut x, black_box(u)))
        })
    });

    for mode in [IsmcMode::Smc, IsmcMode::Pid] {
        let spec = IsmcSpec {
            mode,
            kappa: 100.0,
            eps: 0.005,
            ff_delay: 3,
            derivative: Derivative::Bdf2,
        };
        let mut law = spec.build(&model).unwrap();
        let mut y = 0.0;
        group.bench_function(format!("ISMC step ({mode:?})"), |b| {
            b.iter(|| {
                y += 1e-9;
                black_box(law.step(black_box(&Setpoint::hold(1e-6)), black_box(y)))
            })
        });
    }
    group.finish();
}

/// Prints the ratios from criterion's estimates once the group is done.
fn report(_: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/criterion/step");
    let read = |name: &str| -> Option<f64> {
        let path = dir.join(name).join("new/estimates.json");
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
        v["median"]["point_estimate"].as_f64()
    };
    let Some(base) = read("bare 8th-order state-space update") else {
        return;
    };
    println!("\n{:<40} {:>10} {:>8}", "step", "ns", "ratio");
    println!(
        "{:<40} {:>10.2} {:>8.2}",
        "bare 8th-order state-space update", base, 1.0
    );
    for name in ["ISMC step (Smc)", "ISMC step (Pid)"] {
        if let Some(ns) = read(name) {
            println!("{:<40} {:>10.2} {:>8.2}", name, ns, ns / base);
        }
    }
}

criterion_group!(benches, bench, report);
criterion_main!(benches);
