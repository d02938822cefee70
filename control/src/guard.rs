//! The guard of a tuning experiment: what says that trial gains must go before the daemon's
//! own limits fault the axis. Two measures, each against a configured limit:
//! - the tracking error |e| against a guard band (below the daemon's error limit);
//! - chatter: the RMS of the switching force's first difference, averaged over a short
//!   window. The first difference weighs a frequency f by 2·sin(πf/fs) — 1 at fs/6, 2 at
//!   Nyquist — so the measure is the energy of u_sw in the upper part of the band, where a
//!   boundary layer too thin for the sample rate (κ/ε past its limit) makes the law switch
//!   from sample to sample, and little of a smooth move's switching force.

/// The limits of the guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardLimits {
    /// |e| above this trips, m.
    pub error_m: f64,
    /// RMS of Δu_sw over the window above this trips, N.
    pub chatter_n: f64,
    /// Averaging window of the chatter measure, samples.
    pub window: u32,
}

/// Why the guard tripped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GuardTrip {
    /// |e| left the band (the error, m).
    Error(f64),
    /// The switching force chattered (the RMS of its first difference, N).
    Chatter(f64),
}

/// The guard's state: the last switching force and the running mean of Δu_sw².
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guard {
    limits: GuardLimits,
    last_u_sw: Option<f64>,
    mean_sq: f64,
}

impl Guard {
    /// A guard that has seen nothing.
    pub fn new(limits: GuardLimits) -> Self {
        Self {
            limits,
            last_u_sw: None,
            mean_sq: 0.0,
        }
    }

    /// Forgets the history (new trial gains start from a clean measure).
    pub fn reset(&mut self) {
        self.last_u_sw = None;
        self.mean_sq = 0.0;
    }

    /// The chatter measure now, N.
    pub fn chatter_n(&self) -> f64 {
        self.mean_sq.sqrt()
    }

    /// Takes one sample's error and switching force; says whether the guard trips.
    pub fn observe(&mut self, error_m: f64, u_sw_n: f64) -> Option<GuardTrip> {
        if let Some(last) = self.last_u_sw {
            let d = u_sw_n - last;
            let alpha = 1.0 / f64::from(self.limits.window.max(1));
            self.mean_sq += alpha * (d * d - self.mean_sq);
        }
        self.last_u_sw = Some(u_sw_n);
        // Written so that a NaN error trips the guard too.
        if error_m.is_nan() || error_m.abs() > self.limits.error_m {
            return Some(GuardTrip::Error(error_m));
        }
        let chatter = self.chatter_n();
        (chatter > self.limits.chatter_n).then_some(GuardTrip::Chatter(chatter))
    }
}
