//! Cost per sample of the fractional integral D^{ξ−1} (ξ = 0.5) at 10 kHz after a 1 s and a
//! 100 s run: the streaming form (the same at both) beside full-memory GL (growing with the
//! run), with the ratios, all measured in this run.

#[path = "common/ratio.rs"]
mod ratio;

use std::hint::black_box;

use control::fractional::{FullMemoryGl, StreamingGl};
use criterion::{Criterion, criterion_group, criterion_main};

const PERIOD_S: f64 = 1e-4;
const RUNS_S: [u64; 2] = [1, 100];

fn input(k: usize) -> f64 {
    (k as f64 * 1e-3).sin()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("fractional");
    group.sample_size(20);
    for run_s in RUNS_S {
        let n = (run_s as f64 / PERIOD_S) as usize;
        let mut fast = StreamingGl::new(0.5, PERIOD_S).unwrap();
        for k in 0..n {
            fast.step(input(k));
        }
        let name = format!("streaming after {run_s} s");
        group.bench_function(&name, |b| {
            b.iter_custom(|iters| {
                ratio::timed(&name, iters, || {
                    black_box(fast.step(black_box(0.3)));
                })
            })
        });

        let mut full = FullMemoryGl::new(0.5, PERIOD_S).unwrap();
        full.preload(&(0..n).map(input).collect::<Vec<_>>());
        let name = format!("full memory after {run_s} s");
        group.bench_function(&name, |b| {
            b.iter_custom(|iters| {
                ratio::timed(&name, iters, || {
                    // Back to n past samples, so every step is timed at the same run length.
                    full.rewind(n);
                    black_box(full.step(black_box(0.3)));
                })
            })
        });
    }
    group.finish();

    println!(
        "\n{:<10} {:>14} {:>16} {:>12}",
        "run", "streaming ns", "full-memory ns", "full/stream"
    );
    let first = ratio::best_ns("streaming after 1 s");
    for run_s in RUNS_S {
        let fast = ratio::best_ns(&format!("streaming after {run_s} s"));
        let full = ratio::best_ns(&format!("full memory after {run_s} s"));
        if let (Some(fast), Some(full)) = (fast, full) {
            println!(
                "{:<10} {fast:>14.1} {full:>16.1} {:>12.1}",
                format!("{run_s} s"),
                full / fast
            );
        }
    }
    if let (Some(a), Some(b)) = (first, ratio::best_ns("streaming after 100 s")) {
        println!("streaming 100 s / 1 s: {:.2}", b / a);
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
