//! One (κ, ε) gradient evaluation in lifted form (Toeplitz matrices) beside the O(n) forward
//! form, for n = 750 and n = 5000 samples, and the forward form alone at n = 10⁶: median
//! time of repeated runs, the ratio, and the peak heap memory of each evaluation.
//!
//! `cargo bench -p control --bench gradient`

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use control::any_law::IsmcSpec;
use control::ismc::gradient::{SensitivityModel, gradients_forward, gradients_lifted};
use control::ismc::wafer_exchange::WaferExchange;
use control::ismc::{Derivative, IsmcGains, IsmcMode};
use control::models::seed000;

/// Tracks the heap in use and its peak.
struct Peak;

static IN_USE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Peak {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let now = IN_USE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(now, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        IN_USE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Peak = Peak;

/// Median seconds over `reps` runs and the peak heap growth of one run, bytes.
fn measure(reps: usize, mut f: impl FnMut()) -> (f64, usize) {
    let base = IN_USE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    f();
    let peak = PEAK.load(Ordering::Relaxed) - base;
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[reps / 2], peak)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // cargo bench --list
    }
    let model = seed000();
    let sm = SensitivityModel::new(&model, Derivative::Bdf2).unwrap();
    let gains = IsmcGains::new(100.0, 0.005).unwrap();
    let spec = IsmcSpec {
        mode: IsmcMode::Smc,
        kappa: 100.0,
        eps: 0.005,
        ff_delay: 3,
        derivative: Derivative::Bdf2,
    };
    let run = WaferExchange::default().run(&model, &mut spec.build(&model).unwrap());
    // σ of the experiment, repeated to any length (the cost does not depend on its values).
    let sigma =
        |n: usize| -> Vec<f64> { run.trace.sliding.iter().copied().cycle().take(n).collect() };

    println!(
        "{:<10} {:>16} {:>12} {:>16} {:>12} {:>10}",
        "n", "lifted [ms]", "peak [MiB]", "forward [ms]", "peak [MiB]", "ratio"
    );
    let mib = |b: usize| b as f64 / (1024.0 * 1024.0);
    for (n, reps) in [(750, 9), (5000, 3)] {
        let s = sigma(n);
        let (tl, ml) = measure(reps, || {
            std::hint::black_box(gradients_lifted(&sm, &s, gains, IsmcMode::Smc, 0..n).unwrap());
        });
        let (tf, mf) = measure(reps * 5, || {
            std::hint::black_box(gradients_forward(&sm, &s, gains, IsmcMode::Smc, 0..n));
        });
        println!(
            "{:<10} {:>16.3} {:>12.2} {:>16.4} {:>12.3} {:>10.0}",
            n,
            tl * 1e3,
            mib(ml),
            tf * 1e3,
            mib(mf),
            tl / tf
        );
    }
    let n = 1_000_000;
    let s = sigma(n);
    // The window is the whole run, so the output itself is 2 × 8 MB; the state is O(1).
    let (tf, mf) = measure(3, || {
        std::hint::black_box(gradients_forward(&sm, &s, gains, IsmcMode::Smc, 0..n));
    });
    println!(
        "{:<10} {:>16} {:>12} {:>16.1} {:>12.2} {:>10}",
        n,
        "(O(n²): 8 TB)",
        "-",
        tf * 1e3,
        mib(mf),
        "-"
    );
    println!(
        "forward form: {:.1} ns per sample at n = 10⁶",
        tf / n as f64 * 1e9
    );
}
