//! The scanning profile of seed 002 (Fig. 6a) and the per-phase error measures of
//! Figs. 11-12.
//!
//! A scan is idle, accelerate, scan at constant velocity, decelerate, hold, and the same
//! back to the start, then idle again. The acceleration is piecewise constant (the paper
//! designs the acceleration and integrates it), so the setpoint is continuous in position
//! and velocity and steps in acceleration.

use serde::{Deserialize, Serialize};

use crate::law::Setpoint;
use crate::profile::{Profile, ProfileError};

/// The timing and size of a scan.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanSpec {
    /// Idle before the scan and after the return, s.
    pub idle_s: f64,
    /// Each acceleration or deceleration, s.
    pub ad_s: f64,
    /// Each constant-velocity scan, s.
    pub scan_s: f64,
    /// Hold at the far end between the two scans, s.
    pub hold_s: f64,
    /// Peak acceleration, m/s² (the scan velocity is accel · ad_s).
    pub accel_mps2: f64,
}

/// What the reference is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScanPhase {
    /// At rest (IP).
    Idle,
    /// Accelerating or decelerating (A/D).
    AccelDecel,
    /// Constant velocity (SP).
    Scan,
}

const SEGMENTS: usize = 9;
/// See [`ScanProfile::segment`].
const BOUNDARY_TOLERANCE_S: f64 = 1e-9;

/// A forth-and-back scan, evaluated sample by sample without allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanProfile {
    /// Segment start times, s; `t[SEGMENTS]` is the end of the last idle.
    t: [f64; SEGMENTS + 1],
    accel: [f64; SEGMENTS],
    phase: [ScanPhase; SEGMENTS],
    /// Position and velocity at each segment start.
    start: [[f64; 2]; SEGMENTS + 1],
}

impl ScanProfile {
    /// Plans the scan from 0 m in the positive direction.
    pub fn new(spec: ScanSpec) -> Result<Self, ProfileError> {
        let ScanSpec {
            idle_s,
            ad_s,
            scan_s,
            hold_s,
            accel_mps2: a,
        } = spec;
        for (name, x) in [("idle", idle_s), ("scan", scan_s), ("hold", hold_s)] {
            if !(x.is_finite() && x >= 0.0) {
                return Err(ProfileError(format!(
                    "scan {name} time must be >= 0, got {x}"
                )));
            }
        }
        for (name, x) in [("A/D time", ad_s), ("acceleration", a)] {
            if !(x.is_finite() && x > 0.0) {
                return Err(ProfileError(format!(
                    "scan {name} must be positive, got {x}"
                )));
            }
        }
        use ScanPhase::{AccelDecel as Ad, Idle, Scan};
        let durations = [
            idle_s, ad_s, scan_s, ad_s, hold_s, ad_s, scan_s, ad_s, idle_s,
        ];
        let accel = [0.0, a, 0.0, -a, 0.0, -a, 0.0, a, 0.0];
        let phase = [Idle, Ad, Scan, Ad, Idle, Ad, Scan, Ad, Idle];
        let mut t = [0.0; SEGMENTS + 1];
        let mut start = [[0.0; 2]; SEGMENTS + 1];
        for i in 0..SEGMENTS {
            t[i + 1] = t[i] + durations[i];
            start[i + 1] = integrate(start[i], accel[i], durations[i]);
        }
        // The return lands exactly on the start despite rounding.
        start[SEGMENTS - 1] = [0.0, 0.0];
        start[SEGMENTS] = [0.0, 0.0];
        Ok(Self {
            t,
            accel,
            phase,
            start,
        })
    }

    /// Time at the end of the last idle, s: the run length the scan is meant for.
    pub fn total_s(&self) -> f64 {
        self.t[SEGMENTS]
    }

    /// How far the scan goes from its start, m.
    pub fn stroke_m(&self) -> f64 {
        self.start[4][0] - self.start[0][0]
    }

    /// The same scan from `from_m` (`new` plans it from 0 m): forth and back from there.
    pub fn starting_at(mut self, from_m: f64) -> Self {
        for s in &mut self.start {
            s[0] += from_m;
        }
        self
    }

    /// The phase at `t_s` (idle outside the profile).
    pub fn phase(&self, t_s: f64) -> ScanPhase {
        self.segment(t_s).map_or(ScanPhase::Idle, |i| self.phase[i])
    }

    /// The intervals [start, end) of the two scanning phases, s.
    pub fn scan_intervals(&self) -> [(f64, f64); 2] {
        [(self.t[2], self.t[3]), (self.t[6], self.t[7])]
    }

    fn segment(&self, t_s: f64) -> Option<usize> {
        if !(t_s >= 0.0 && t_s < self.t[SEGMENTS]) {
            return None;
        }
        // A boundary that falls on a sample must not be lost to rounding in the segment sums
        // (0.2 + 0.012 + 0.4 is not 6120 · 1e-4 in floating point): times within 1 ns of a
        // boundary belong to the segment after it. Otherwise a sampled law sees the
        // acceleration step one sample late, a 0.1 µm error at 10 m/s² and 10 kHz.
        let ends = &self.t[1..];
        Some(
            ends.partition_point(|&end| end <= t_s + BOUNDARY_TOLERANCE_S)
                .min(SEGMENTS - 1),
        )
    }
}

fn integrate([p, v]: [f64; 2], a: f64, dt: f64) -> [f64; 2] {
    [p + v * dt + 0.5 * a * dt * dt, v + a * dt]
}

impl Profile for ScanProfile {
    fn sample(&self, t_s: f64) -> Setpoint {
        match self.segment(t_s) {
            Some(i) => {
                let [p, v] = integrate(self.start[i], self.accel[i], t_s - self.t[i]);
                Setpoint {
                    position_m: p,
                    velocity_mps: v,
                    accel_mps2: self.accel[i],
                }
            }
            None => Setpoint::hold(self.start[0][0]),
        }
    }

    fn duration_s(&self) -> f64 {
        self.t[SEGMENTS - 1]
    }
}

/// RMS and maximum of |e| over a set of samples, m.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// √(Σe²/n), m.
    pub rms_m: f64,
    /// max |e|, m.
    pub max_m: f64,
}

impl ErrorStats {
    /// Over `errors` (zero for none).
    pub fn of(errors: impl IntoIterator<Item = f64>) -> Self {
        let (mut sum, mut max, mut n) = (0.0, 0.0_f64, 0usize);
        for e in errors {
            sum += e * e;
            max = max.max(e.abs());
            n += 1;
        }
        Self {
            rms_m: if n == 0 { 0.0 } else { (sum / n as f64).sqrt() },
            max_m: max,
        }
    }
}

/// The valid scanning error and time of Fig. 12, made well-posed.
///
/// The paper defines e_s as half the narrowest band the error enters and never leaves
/// during a scan, and t_p as the time spent in it; as written the narrowest band shrinks to
/// the last sample's |e| as t_p → 0. Here the two are fixed apart:
/// - e_s: the narrowest band (half-width) the error never leaves during the last
///   `valid_fraction` of the scan, i.e. the max |e| once a fixed settling allowance of
///   (1 − valid_fraction)·t_s has passed;
/// - t_p/t_s: the fraction of the scan after the error's last exit from a fixed band
///   ±`band_m`, the same band for every controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ValidScan {
    /// e_s, m.
    pub e_s_m: f64,
    /// t_p/t_s.
    pub tp_over_ts: f64,
}

impl ValidScan {
    /// Over one scan whose errors are `errors` (one per sample, in time order).
    pub fn of(errors: &[f64], valid_fraction: f64, band_m: f64) -> Self {
        let n = errors.len();
        if n == 0 {
            return Self {
                e_s_m: 0.0,
                tp_over_ts: 0.0,
            };
        }
        let first_valid = ((1.0 - valid_fraction.clamp(0.0, 1.0)) * n as f64).round() as usize;
        let e_s_m = errors[first_valid.min(n - 1)..]
            .iter()
            .fold(0.0_f64, |m, e| m.max(e.abs()));
        let inside = errors
            .iter()
            .rev()
            .take_while(|e| e.abs() <= band_m)
            .count();
        Self {
            e_s_m,
            tp_over_ts: inside as f64 / n as f64,
        }
    }
}
