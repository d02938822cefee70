//! Per-iteration times recorded from criterion's own timing loop (`iter_custom`), so a
//! bench can print ratios of benchmarks measured in the same run.

use std::cell::RefCell;
use std::time::{Duration, Instant};

thread_local! {
    static BEST_NS: RefCell<Vec<(String, f64)>> = const { RefCell::new(Vec::new()) };
}

/// Times `iters` calls of `f`, keeps the best ns per call under `name`, returns the time.
pub fn timed(name: &str, iters: u64, mut f: impl FnMut()) -> Duration {
    let start = Instant::now();
    for _ in 0..iters {
        f();
    }
    let elapsed = start.elapsed();
    let ns = elapsed.as_nanos() as f64 / iters.max(1) as f64;
    BEST_NS.with(|b| {
        let mut b = b.borrow_mut();
        match b.iter_mut().find(|(n, _)| n == name) {
            Some((_, best)) => *best = best.min(ns),
            None => b.push((name.to_string(), ns)),
        }
    });
    elapsed
}

/// The best ns per call recorded under `name`.
pub fn best_ns(name: &str) -> Option<f64> {
    BEST_NS.with(|b| {
        b.borrow()
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, ns)| *ns)
    })
}
