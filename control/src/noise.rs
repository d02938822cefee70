//! Seeded Gaussian noise that gives the same numbers on every machine and every version.
//!
//! Written out here (xoshiro256++ seeded by SplitMix64, Box-Muller) rather than taken from
//! `rand`, whose generators do not promise the same stream across releases: lockstep runs
//! across processes and recordings must reproduce bit for bit.

/// A seeded stream of N(0, σ²) samples.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianNoise {
    std: f64,
    s: [u64; 4],
    spare: Option<f64>,
}

impl GaussianNoise {
    /// Noise of standard deviation `std` from `seed`.
    pub fn new(std: f64, seed: u64) -> Self {
        let mut sm = seed;
        let mut next = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self {
            std,
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) * (1.0 / (1u64 << 53) as f64)
    }

    /// The next sample.
    pub fn sample(&mut self) -> f64 {
        if self.std == 0.0 {
            return 0.0;
        }
        if let Some(z) = self.spare.take() {
            return self.std * z;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let th = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * th.sin());
        self.std * r * th.cos()
    }
}
