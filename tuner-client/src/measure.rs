//! One reference on the running axis, a move or a scan, and what the host's timing cost it
//! in control terms: the tracking error per phase, J, the cycles the host disturbed, the
//! command delay. The same command on a lockstep and on a realtime stack gives the two
//! columns of the jitter-cost table (`bench/jitter-cost`).

use serde::Serialize;

use control::scan::ErrorStats;
use ipc_types::{RequestKind, TraceSample, trace_flags};

use crate::ipc::Axis;
use crate::live::Tap;

/// What to run.
#[derive(Debug, Clone)]
pub enum Reference {
    /// A move to `to_m` with the daemon's profile `profile`; J over the `settle` cycles at
    /// rest after it (the wafer-exchange experiment's window).
    Move {
        /// Target, m.
        to_m: f64,
        /// The daemon's profile (its default if `None`).
        profile: Option<String>,
    },
    /// The daemon's scan `name`; J over its constant-velocity phases (seed 002's scan error).
    Scan {
        /// The scan's name (the daemon's only one if empty).
        name: String,
    },
}

/// The RMS and max |e| of each phase of the reference (`None` where it has no samples).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Phases {
    /// At rest before or within the reference (idle, hold).
    pub idle: Option<ErrorStats>,
    /// Accelerating or decelerating.
    pub accel_decel: Option<ErrorStats>,
    /// At constant velocity (a scan).
    pub constant_velocity: Option<ErrorStats>,
    /// At rest after the reference, for the settle window.
    pub settle: Option<ErrorStats>,
}

/// What one reference cost.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Measurement {
    /// Cycles measured: the reference and the settle window.
    pub cycles: usize,
    /// J = Σe², m², over `cost_over`.
    pub cost_m2: f64,
    /// The samples J sums over.
    pub cost_over: &'static str,
    /// max |e| over all cycles, m.
    pub max_abs_error_m: f64,
    /// Per phase.
    pub phases: Phases,
    /// Cycles the loop had no good sample for (the held command went out).
    pub missed: usize,
    /// Commands written later than a period after their sample's latch (held by the plant
    /// for a period); `None` in lockstep, where the plant waits for every command.
    pub late_commands: Option<usize>,
    /// Mean sample latch → command written, µs: the d the plant applied the commands with
    /// (`None` in lockstep: the plant applies each at its sample instant).
    pub mean_command_delay_us: Option<f64>,
    /// Its largest value, µs.
    pub max_command_delay_us: Option<f64>,
}

#[derive(Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    AccelDecel,
    ConstantVelocity,
    Settle,
}

fn phase(s: &TraceSample, end_cycle: u64) -> Phase {
    if s.cycle >= end_cycle {
        Phase::Settle
    } else if s.a_mps2 != 0.0 {
        Phase::AccelDecel
    } else if s.v_mps != 0.0 {
        Phase::ConstantVelocity
    } else {
        Phase::Idle
    }
}

/// The measures of `samples` (one per cycle, from the reference's first cycle to the end
/// of the settle window, which starts at `end_cycle`); J over the settle window for a move,
/// over the constant-velocity phases for a scan. A command is late after `late_after_ns`
/// (`None` in lockstep).
pub fn of(
    samples: &[TraceSample],
    end_cycle: u64,
    late_after_ns: Option<u64>,
    scan: bool,
) -> Measurement {
    let errors = |p: Phase| {
        samples
            .iter()
            .filter(move |s| phase(s, end_cycle) == p)
            .map(|s| s.e_m)
    };
    let stats = |p: Phase| (errors(p).next().is_some()).then(|| ErrorStats::of(errors(p)));
    let (cost_phase, cost_over) = match scan {
        true => (
            Phase::ConstantVelocity,
            "the constant-velocity (scan) phases",
        ),
        false => (Phase::Settle, "the settle window at rest after the move"),
    };
    let delays: Vec<f64> = samples
        .iter()
        .filter(|s| s.command_delay_ns > 0)
        .map(|s| f64::from(s.command_delay_ns) * 1e-3)
        .collect();
    Measurement {
        cycles: samples.len(),
        cost_m2: errors(cost_phase).map(|e| e * e).sum(),
        cost_over,
        max_abs_error_m: samples.iter().map(|s| s.e_m.abs()).fold(0.0, f64::max),
        phases: Phases {
            idle: stats(Phase::Idle),
            accel_decel: stats(Phase::AccelDecel),
            constant_velocity: stats(Phase::ConstantVelocity),
            settle: stats(Phase::Settle),
        },
        missed: samples
            .iter()
            .filter(|s| s.flags & (trace_flags::MISSED | trace_flags::BAD_SAMPLE) != 0)
            .count(),
        late_commands: late_after_ns.map(|late| {
            samples
                .iter()
                .filter(|s| u64::from(s.command_delay_ns) > late)
                .count()
        }),
        mean_command_delay_us: late_after_ns
            .map(|_| delays.iter().sum::<f64>() / delays.len().max(1) as f64),
        max_command_delay_us: late_after_ns.map(|_| delays.iter().copied().fold(0.0, f64::max)),
    }
}

/// Runs `reference` on `axis` (Enabled, at rest), takes every trace sample from its first
/// cycle to `settle_cycles` after its end, and measures them (see [`of`]).
pub fn run(
    axis: Axis,
    reference: &Reference,
    settle_cycles: u64,
    late_after_ns: Option<u64>,
) -> Result<Measurement, String> {
    let mut tap = Tap::open(&axis)?;
    tap.pump()?;
    tap.start();
    let (kind, to, profile, scan) = match reference {
        Reference::Move { to_m, profile } => (RequestKind::Move, *to_m, profile.as_deref(), false),
        Reference::Scan { name } => (RequestKind::Scan, 0.0, Some(name.as_str()), true),
    };
    let (_, start) = axis.command(kind, to, profile, &mut || tap.pump())?;
    tap.keep_from(start);
    // A cycle the loop saw (not one it stepped through after a gap) outside the reference.
    let ended = |s: &TraceSample| {
        s.cycle > start && s.flags & (trace_flags::PROFILE_ACTIVE | trace_flags::MISSED) == 0
    };
    tap.wait_for(&axis.name, "end of the reference", ended)?;
    // The newest sample is past the end; the end is the first one past it (a pump can
    // bring many samples at once: in lockstep the loop runs far faster than real time).
    let end = tap.buf.iter().find(|s| ended(s)).map_or(start, |s| s.cycle);
    tap.wait_for(&axis.name, "end of the settle window", |s| {
        s.cycle + 1 >= end + settle_cycles
    })?;
    if let Some(lost) = tap.lost.take() {
        return Err(format!(
            "{lost}: measure again (the recorder keeps every sample)"
        ));
    }
    let samples: Vec<TraceSample> = tap
        .buf
        .iter()
        .copied()
        .filter(|s| s.cycle < end + settle_cycles)
        .collect();
    Ok(of(&samples, end, late_after_ns, scan))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(cycle: u64, v: f64, a: f64, active: bool, e: f64, delay_ns: u32) -> TraceSample {
        TraceSample {
            cycle,
            v_mps: v,
            a_mps2: a,
            e_m: e,
            state: 1,
            flags: if active {
                trace_flags::PROFILE_ACTIVE
            } else {
                0
            },
            command_delay_ns: delay_ns,
            ..TraceSample::default()
        }
    }

    #[test]
    fn each_cycle_counts_in_the_phase_its_setpoint_is_in_and_j_sums_the_cost_phase() {
        let s = [
            sample(0, 0.0, 0.0, true, 1e-9, 10_000),
            sample(1, 0.1, 10.0, true, -4e-9, 20_000),
            sample(2, 0.2, 0.0, true, 3e-9, 30_000),
            sample(3, 0.2, 0.0, true, -3e-9, 250_000),
            sample(4, 0.0, 0.0, false, 2e-9, 40_000),
        ];
        let scan = of(&s, 4, Some(200_000), true);
        assert_eq!(scan.cycles, 5);
        assert!((scan.cost_m2 - 18e-18).abs() < 1e-30, "{}", scan.cost_m2);
        assert_eq!(scan.max_abs_error_m, 4e-9);
        assert_eq!(scan.phases.constant_velocity.map(|p| p.rms_m), Some(3e-9));
        assert_eq!(scan.phases.accel_decel.map(|p| p.max_m), Some(4e-9));
        assert_eq!(scan.phases.idle.map(|p| p.rms_m), Some(1e-9));
        assert_eq!(scan.late_commands, Some(1));
        assert!((scan.mean_command_delay_us.unwrap() - 70.0).abs() < 1e-9);
        let mv = of(&s, 4, Some(200_000), false);
        assert!((mv.cost_m2 - 4e-18).abs() < 1e-30, "{}", mv.cost_m2);
        assert_eq!(of(&s[..4], 4, Some(200_000), false).phases.settle, None);
        let lockstep = of(&s, 4, None, false);
        assert_eq!(
            (lockstep.late_commands, lockstep.mean_command_delay_us),
            (None, None)
        );
    }
}
