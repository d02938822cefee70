//! Setpoint profiles evaluated sample by sample: a pure function of time, no allocation.

use serde::{Deserialize, Serialize};

use crate::law::Setpoint;

/// Something that gives the setpoint at time t (seconds from the start of the profile).
pub trait Profile {
    /// The setpoint at `t_s`; before 0 it is the start, after the end it holds the end.
    fn sample(&self, t_s: f64) -> Setpoint;
    /// Time at which the setpoint comes to rest at its end, s.
    fn duration_s(&self) -> f64;
}

/// Limits of a point-to-point move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MoveLimits {
    /// Peak velocity, m/s.
    pub velocity_mps: f64,
    /// Peak acceleration, m/s².
    pub accel_mps2: f64,
    /// Peak jerk, m/s³.
    pub jerk_mps3: f64,
}

crate::error::message_error!(
    /// Why a move cannot be planned.
    ProfileError
);

/// A jerk-limited (third-order, seven-segment) point-to-point move: jerk ±J, then constant
/// acceleration, then cruise, mirrored for the stop. Short moves drop the cruise and, if
/// needed, the constant-acceleration segments, so no limit is ever exceeded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JerkLimitedMove {
    /// Segment start times, s; `t[7]` is the end.
    t: [f64; 8],
    /// Jerk of each segment, m/s³ (signed for the direction of travel).
    jerk: [f64; 7],
    /// State (position, velocity, acceleration) at each segment start.
    start: [[f64; 3]; 8],
}

impl JerkLimitedMove {
    /// Plans a move from `from_m` to `to_m` within `limits`.
    pub fn new(from_m: f64, to_m: f64, limits: MoveLimits) -> Result<Self, ProfileError> {
        let MoveLimits {
            velocity_mps: v,
            accel_mps2: a,
            jerk_mps3: j,
        } = limits;
        for (name, x) in [("velocity", v), ("acceleration", a), ("jerk", j)] {
            if !(x.is_finite() && x > 0.0) {
                return Err(ProfileError(format!(
                    "move {name} limit must be positive, got {x}"
                )));
            }
        }
        if !(from_m.is_finite() && to_m.is_finite()) {
            return Err(ProfileError("move end points must be finite".into()));
        }
        let dist = (to_m - from_m).abs();
        let dir = if to_m >= from_m { 1.0 } else { -1.0 };
        // Durations: jerk phase tj, constant acceleration ta, cruise tv.
        let mut tj = (a / j).min((v / j).sqrt());
        let mut ta = v / (j * tj) - tj;
        let peak_v = j * tj * (tj + ta);
        let accel_dist = peak_v * (2.0 * tj + ta);
        let tv;
        if dist >= accel_dist {
            tv = (dist - accel_dist) / peak_v;
        } else {
            tv = 0.0;
            // No cruise: dist = J tj (tj + ta)(2 tj + ta); first keep tj at the accel limit.
            tj = a / j;
            ta = 0.5 * (-3.0 * tj + (tj * tj + 4.0 * dist / (j * tj)).sqrt());
            if ta < 0.0 || j * tj * (tj + ta) > v {
                ta = 0.0;
                tj = (dist / (2.0 * j)).cbrt();
            }
        }
        let durations = [tj, ta, tj, tv, tj, ta, tj];
        let jerk = [j, 0.0, -j, 0.0, -j, 0.0, j].map(|x| x * dir);
        let mut t = [0.0; 8];
        let mut start = [[0.0; 3]; 8];
        start[0] = [from_m, 0.0, 0.0];
        for i in 0..7 {
            t[i + 1] = t[i] + durations[i];
            start[i + 1] = integrate(start[i], jerk[i], durations[i]);
        }
        // Land exactly on the target despite rounding in the segment sums.
        start[7] = [to_m, 0.0, 0.0];
        Ok(Self { t, jerk, start })
    }

    /// Where the move ends, m.
    pub fn target_m(&self) -> f64 {
        self.start[7][0]
    }
}

fn integrate([p, v, a]: [f64; 3], j: f64, dt: f64) -> [f64; 3] {
    [
        p + v * dt + a * dt * dt / 2.0 + j * dt * dt * dt / 6.0,
        v + a * dt + j * dt * dt / 2.0,
        a + j * dt,
    ]
}

impl Profile for JerkLimitedMove {
    fn sample(&self, t_s: f64) -> Setpoint {
        let state = if t_s <= 0.0 {
            self.start[0]
        } else if t_s >= self.t[7] - 1e-12 {
            // (within rounding of the segment sums: land exactly on the target)
            self.start[7]
        } else {
            let i = (0..7).rev().find(|&i| t_s >= self.t[i]).unwrap_or(0);
            integrate(self.start[i], self.jerk[i], t_s - self.t[i])
        };
        Setpoint {
            position_m: state[0],
            velocity_mps: state[1],
            accel_mps2: state[2],
        }
    }

    fn duration_s(&self) -> f64 {
        self.t[7]
    }
}

/// A profile started at sample `start_k` of a loop with sample time `period_s`: the setpoint
/// as a function of the sample number, the form the daemon's loop and the simulator share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scheduled<P> {
    /// The profile.
    pub profile: P,
    /// Sample at which it starts.
    pub start_k: u64,
    /// Loop sample time, s.
    pub period_s: f64,
}

impl<P: Profile> Scheduled<P> {
    /// The setpoint of sample `k`.
    pub fn at(&self, k: u64) -> Setpoint {
        let t = (k as f64 - self.start_k as f64) * self.period_s;
        self.profile.sample(t)
    }

    /// First sample at which the profile is at rest at its end.
    pub fn end_k(&self) -> u64 {
        // Less a hair, so that a duration of a whole number of periods is not rounded up by
        // the last bit of its floating-point sum.
        self.start_k + (self.profile.duration_s() / self.period_s - 1e-9).ceil() as u64
    }
}
