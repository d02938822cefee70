//! The excitation: a multisine with a flat amplitude spectrum over a band, on the DFT lines of
//! an integer-period record, with random phases.
//!
//! x(t) = a · Σ_k cos(2π k t / N + φ_k), k over every line with F1 ≤ k/(N ΔT) ≤ F2, a
//! chosen so that max |x| over a period is the requested peak force (what an envelope
//! bounds). The phases are one of two ([`Phases`]):
//! - random, φ_k uniform on [0, 2π) from a seed: a noise-like signal, crest factor (peak /
//!   RMS) about 3 to 4 for a few hundred lines;
//! - a sweep, Schroeder's φ_i = −π i²/K for the i-th of K lines: line i's group delay is
//!   i N/K samples, so the signal is a sine whose frequency runs linearly from F1 to F2 once
//!   per period — a swept sine that is periodic, with the same exactly flat lines and so the
//!   same estimator, and a crest factor about 1.5: at one peak force each line gets about
//!   twice the amplitude of random phases.
//!
//! The crest factor is reported so the operator can see how much of the peak force it costs.
//!
//! The table of one period is computed once, when the request is validated (it allocates);
//! [`ExcitationPlayer`] then plays it sample by sample without allocating, for the real-time
//! loop.

use super::IdentError;

/// How the lines' phases are chosen (see the module's doc).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phases {
    /// Uniform random from the spec's seed.
    #[default]
    Random,
    /// Schroeder's: a linear sweep from F1 to F2 once per period.
    Sweep,
}

/// What to excite: the band, the record, the peak force and the phases.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MultisineSpec {
    /// Samples in one period N (the frequency resolution is 1/(N ΔT)).
    pub period_samples: usize,
    /// Lowest excited frequency F1, Hz.
    pub f_lo_hz: f64,
    /// Highest excited frequency F2, Hz.
    pub f_hi_hz: f64,
    /// Peak of the excitation force over a period, N.
    pub peak_n: f64,
    /// Random phases or a sweep.
    pub phases: Phases,
    /// Seed of the random phases.
    pub seed: u64,
}

/// Longest period this module builds, samples (10 s at 5 kHz): the table is that long.
pub const MAX_PERIOD_SAMPLES: usize = 1 << 16;

/// One period of a multisine, ready to play.
#[derive(Debug, Clone, PartialEq)]
pub struct Multisine {
    spec: MultisineSpec,
    sample_period_s: f64,
    lines: Vec<usize>,
    line_amplitude_n: f64,
    table: Vec<f64>,
    crest_factor: f64,
}

/// SplitMix64: the phases must be the same on every machine and version, like the noise.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The DFT lines k (0 < k < N/2) whose frequency k/(N ΔT) lies in [f_lo, f_hi].
pub fn band_lines(n: usize, sample_period_s: f64, f_lo_hz: f64, f_hi_hz: f64) -> Vec<usize> {
    let df = 1.0 / (n as f64 * sample_period_s);
    (1..n.div_ceil(2))
        .filter(|&k| {
            let f = k as f64 * df;
            f >= f_lo_hz * (1.0 - 1e-12) && f <= f_hi_hz * (1.0 + 1e-12)
        })
        .collect()
}

impl Multisine {
    /// Checks the request and builds the period's table (allocates N samples).
    pub fn new(spec: MultisineSpec, sample_period_s: f64) -> Result<Self, IdentError> {
        let n = spec.period_samples;
        if !(4..=MAX_PERIOD_SAMPLES).contains(&n) {
            return Err(IdentError(format!(
                "the period must be 4 to {MAX_PERIOD_SAMPLES} samples, got {n}"
            )));
        }
        if !(sample_period_s.is_finite() && sample_period_s > 0.0) {
            return Err(IdentError(format!(
                "sample time must be positive, got {sample_period_s}"
            )));
        }
        let nyquist = 0.5 / sample_period_s;
        if !(spec.f_lo_hz.is_finite()
            && spec.f_hi_hz.is_finite()
            && spec.f_lo_hz > 0.0
            && spec.f_lo_hz <= spec.f_hi_hz
            && spec.f_hi_hz < nyquist)
        {
            return Err(IdentError(format!(
                "the band must satisfy 0 < F1 <= F2 < {nyquist} Hz (Nyquist), got {}:{}",
                spec.f_lo_hz, spec.f_hi_hz
            )));
        }
        if !(spec.peak_n.is_finite() && spec.peak_n > 0.0) {
            return Err(IdentError(format!(
                "the amplitude must be a positive force, got {} N",
                spec.peak_n
            )));
        }
        let lines = band_lines(n, sample_period_s, spec.f_lo_hz, spec.f_hi_hz);
        if lines.is_empty() {
            return Err(IdentError(format!(
                "no DFT line of a {n}-sample period (resolution {:.4} Hz) lies in {}:{} Hz",
                1.0 / (n as f64 * sample_period_s),
                spec.f_lo_hz,
                spec.f_hi_hz
            )));
        }
        let mut state = spec.seed;
        let count = lines.len() as f64;
        let phases: Vec<f64> = (0..lines.len())
            .map(|i| match spec.phases {
                Phases::Random => {
                    let u = (splitmix(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
                    2.0 * std::f64::consts::PI * u
                }
                Phases::Sweep => {
                    // i² / K mod 2 first, so that the phase keeps its digits for many lines.
                    let i = i as f64;
                    -std::f64::consts::PI * ((i * i) % (2.0 * count)) / count
                }
            })
            .collect();
        // cos(2π k t / N + φ) with the angle's integer part k·t reduced mod N first, so that
        // the table does not lose digits for large k·t.
        let two_pi_over_n = 2.0 * std::f64::consts::PI / n as f64;
        let mut table: Vec<f64> = (0..n)
            .map(|t| {
                lines
                    .iter()
                    .zip(&phases)
                    .map(|(&k, &ph)| ((k * t % n) as f64 * two_pi_over_n + ph).cos())
                    .sum()
            })
            .collect();
        let peak = table.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let rms = (table.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
        let scale = spec.peak_n / peak;
        for x in &mut table {
            *x *= scale;
        }
        Ok(Self {
            spec,
            sample_period_s,
            lines,
            line_amplitude_n: scale,
            table,
            crest_factor: peak / rms,
        })
    }

    /// The request it was built from.
    pub fn spec(&self) -> &MultisineSpec {
        &self.spec
    }

    /// The excited DFT lines k (frequency k / (N ΔT)).
    pub fn lines(&self) -> &[usize] {
        &self.lines
    }

    /// The excited frequencies, Hz.
    pub fn freqs_hz(&self) -> Vec<f64> {
        let df = 1.0 / (self.spec.period_samples as f64 * self.sample_period_s);
        self.lines.iter().map(|&k| k as f64 * df).collect()
    }

    /// Amplitude of each cosine, N.
    pub fn line_amplitude_n(&self) -> f64 {
        self.line_amplitude_n
    }

    /// Peak over RMS of one period.
    pub fn crest_factor(&self) -> f64 {
        self.crest_factor
    }

    /// One period, N samples, N.
    pub fn table(&self) -> &[f64] {
        &self.table
    }

    /// The excitation at sample `t` of the record (periodic in N).
    pub fn value(&self, t: usize) -> f64 {
        self.table[t % self.table.len()]
    }

    /// A player of `periods` periods of this table (moves the table into it).
    pub fn into_player(self, periods: usize) -> ExcitationPlayer {
        ExcitationPlayer::new(self.table, periods)
    }
}

/// Plays a precomputed period a whole number of times, one sample per call, then zero.
/// Built (allocating) off the real-time thread; [`Self::next_n`] never allocates.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitationPlayer {
    table: Vec<f64>,
    total: usize,
    played: usize,
}

impl ExcitationPlayer {
    /// `periods` periods of `table`.
    pub fn new(table: Vec<f64>, periods: usize) -> Self {
        Self {
            total: table.len() * periods,
            table,
            played: 0,
        }
    }

    /// The next sample of the excitation, N; 0 once every period has been played.
    #[inline]
    pub fn next_n(&mut self) -> f64 {
        if self.played >= self.total {
            return 0.0;
        }
        let x = self.table[self.played % self.table.len()];
        self.played += 1;
        x
    }

    /// Every period has been played.
    pub fn finished(&self) -> bool {
        self.played >= self.total
    }

    /// Samples played so far.
    pub fn played(&self) -> usize {
        self.played
    }

    /// Samples in the whole excitation.
    pub fn total(&self) -> usize {
        self.total
    }

    /// Largest |force| it will play, N.
    pub fn peak_n(&self) -> f64 {
        self.table.iter().fold(0.0f64, |m, x| m.max(x.abs()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 1.0 / 5000.0;

    fn spec() -> MultisineSpec {
        MultisineSpec {
            period_samples: 2500,
            f_lo_hz: 4.0,
            f_hi_hz: 1500.0,
            peak_n: 20.0,
            phases: Phases::Random,
            seed: 7,
        }
    }

    fn sweep() -> MultisineSpec {
        MultisineSpec {
            phases: Phases::Sweep,
            ..spec()
        }
    }

    #[test]
    fn multisine_has_flat_lines_in_band_and_nothing_elsewhere() {
        for spec in [spec(), sweep()] {
            flat_lines_in_band(spec);
        }
        let random = Multisine::new(spec(), T).expect("valid").crest_factor();
        let swept = Multisine::new(sweep(), T).expect("valid").crest_factor();
        assert!(random > 2.0 && random < 6.0, "{random}");
        assert!(swept < 2.0, "{swept}");
    }

    #[test]
    fn the_sweep_runs_from_the_low_to_the_high_end_of_the_band_once_per_period() {
        let ms = Multisine::new(sweep(), T).expect("valid");
        // Zero crossings count the frequency: the band's first quarter (4-378 Hz) is played
        // in the period's first quarter, its last (1126-1500 Hz) in the last.
        let crossings = |x: &[f64]| x.windows(2).filter(|w| w[0] * w[1] < 0.0).count() as f64;
        let q = ms.table().len() / 4;
        let (first, last) = (crossings(&ms.table()[..q]), crossings(&ms.table()[3 * q..]));
        let quarter_s = q as f64 * T;
        // A sine of f Hz crosses zero 2f times a second.
        let (f_first, f_last) = (first / (2.0 * quarter_s), last / (2.0 * quarter_s));
        assert!(f_first > 100.0 && f_first < 300.0, "{f_first} Hz");
        assert!(f_last > 1150.0 && f_last < 1450.0, "{f_last} Hz");
    }

    fn flat_lines_in_band(spec: MultisineSpec) {
        let ms = Multisine::new(spec, T).expect("valid");
        assert_eq!(ms.lines().first(), Some(&2));
        assert_eq!(ms.lines().last(), Some(&750));
        let n = 2500;
        let peak = ms.table().iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!((peak - 20.0).abs() < 1e-12);
        // DFT of the table: amplitude a·N/2 on the excited lines, ~0 on the others.
        for k in [1usize, 2, 3, 100, 750, 751, 1000] {
            let (mut re, mut im) = (0.0, 0.0);
            for (t, x) in ms.table().iter().enumerate() {
                let w = 2.0 * std::f64::consts::PI * ((k * t) % n) as f64 / n as f64;
                re += x * w.cos();
                im -= x * w.sin();
            }
            let amp = 2.0 * (re * re + im * im).sqrt() / n as f64;
            let want = if ms.lines().contains(&k) {
                ms.line_amplitude_n()
            } else {
                0.0
            };
            assert!((amp - want).abs() < 1e-9, "line {k}: {amp} vs {want}");
        }
    }

    #[test]
    fn same_seed_same_table_other_seed_other_phases() {
        let a = Multisine::new(spec(), T).expect("valid");
        let b = Multisine::new(spec(), T).expect("valid");
        let c = Multisine::new(MultisineSpec { seed: 8, ..spec() }, T).expect("valid");
        assert_eq!(a.table(), b.table());
        assert_ne!(a.table(), c.table());
    }

    #[test]
    fn requests_outside_the_rules_are_refused() {
        for bad in [
            MultisineSpec {
                f_hi_hz: 2500.0,
                ..spec()
            },
            MultisineSpec {
                f_lo_hz: 0.0,
                ..spec()
            },
            MultisineSpec {
                f_lo_hz: 600.0,
                f_hi_hz: 500.0,
                ..spec()
            },
            MultisineSpec {
                peak_n: -1.0,
                ..spec()
            },
            MultisineSpec {
                peak_n: f64::NAN,
                ..spec()
            },
            MultisineSpec {
                period_samples: 2,
                ..spec()
            },
            MultisineSpec {
                f_lo_hz: 2.1,
                f_hi_hz: 2.2,
                ..spec()
            },
        ] {
            assert!(Multisine::new(bad, T).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn player_plays_whole_periods_then_zero() {
        let mut p = ExcitationPlayer::new(vec![1.0, 2.0, 3.0], 2);
        let got: Vec<f64> = (0..8).map(|_| p.next_n()).collect();
        assert_eq!(got, [1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 0.0, 0.0]);
        assert!(p.finished());
    }
}
