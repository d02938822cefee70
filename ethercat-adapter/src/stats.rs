//! A histogram of durations in 1 µs bins up to 20 ms (sized once, so recording allocates
//! nothing), and its summary line; the bus's timing histograms, fed from each cycle's
//! [`CycleTimes`].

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
    /// Durations recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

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

/// The timing of one bus cycle, handed off the cycle's thread for the histograms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleTimes {
    /// Since the start of the cycle before, ns (0 for the first).
    pub cycle_ns: u64,
    /// The frame's round trip, ns, if it came back good.
    pub round_trip_ns: Option<u64>,
    /// With DC SYNC0: where the frame passed the drive's clock after its edge, ns.
    pub after_sync0_ns: Option<u64>,
    /// With two frames: the sync instant of the cycle before → its command's frame back, ns.
    pub command_out_ns: Option<u64>,
}

/// The bus's timing histograms since the start.
#[derive(Default)]
pub struct BusTimes {
    /// Frame round trip.
    pub round_trip: Histogram,
    /// Time between the starts of two bus cycles.
    pub cycle_time: Histogram,
    /// With SYNC0: where each frame passed the drive's clock after its edge.
    pub after_sync0: Histogram,
    /// With two frames: sync instant → the command's frame back.
    pub command_out: Histogram,
}

impl BusTimes {
    /// Adds one cycle.
    pub fn record(&mut self, t: &CycleTimes) {
        if t.cycle_ns > 0 {
            self.cycle_time.record(t.cycle_ns);
        }
        if let Some(ns) = t.round_trip_ns {
            self.round_trip.record(ns);
        }
        if let Some(ns) = t.after_sync0_ns {
            self.after_sync0.record(ns);
        }
        if let Some(ns) = t.command_out_ns {
            self.command_out.record(ns);
        }
    }

    /// One line per histogram (the SYNC0 one only with DC, the command's with two frames).
    pub fn lines(&self) -> Vec<String> {
        let mut l = vec![
            format!("frame round trip: {}", self.round_trip.summary()),
            format!("bus cycle time: {}", self.cycle_time.summary()),
        ];
        if self.after_sync0.count() > 0 {
            l.push(format!("frame after SYNC0: {}", self.after_sync0.summary()));
        }
        if self.command_out.count() > 0 {
            l.push(format!(
                "sync → command frame back: {}",
                self.command_out.summary()
            ));
        }
        l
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
