//! A histogram of durations in 1 µs bins up to 20 ms (sized once, so recording allocates
//! nothing), and its summary line.

/// The histogram.
pub struct Histogram {
    bins: Vec<u32>,
    count: u64,
    max_ns: u64,
}

const BINS: usize = 20_000;

impl Default for Histogram {
    fn default() -> Self {
        Self {
            bins: vec![0; BINS],
            count: 0,
            max_ns: 0,
        }
    }
}

impl Histogram {
    /// Adds one duration.
    pub fn record(&mut self, ns: u64) {
        let b = ((ns / 1000) as usize).min(BINS - 1);
        self.bins[b] = self.bins[b].saturating_add(1);
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// The q-quantile, µs (the upper edge of its bin).
    pub fn quantile_us(&self, q: f64) -> u64 {
        let want = ((self.count as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, n) in self.bins.iter().enumerate() {
            seen += u64::from(*n);
            if seen >= want {
                return i as u64 + 1;
            }
        }
        self.max_ns / 1000
    }

    /// `n p50 p99 p99.9 max` in µs, for a log line.
    pub fn summary(&self) -> String {
        if self.count == 0 {
            return "none".into();
        }
        format!(
            "n {} p50 {} p99 {} p99.9 {} max {} µs",
            self.count,
            self.quantile_us(0.5),
            self.quantile_us(0.99),
            self.quantile_us(0.999),
            self.max_ns.div_ceil(1000)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ethercat_histogram_quantiles_are_bin_edges() {
        let mut h = Histogram::default();
        for us in 1..=1000u64 {
            h.record(us * 1000 - 500);
        }
        assert_eq!(h.quantile_us(0.5), 500);
        assert_eq!(h.quantile_us(0.99), 990);
        assert!(h.summary().starts_with("n 1000 p50 500"));
    }
}
