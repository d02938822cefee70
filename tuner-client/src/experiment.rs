//! One tuning experiment: the wafer-exchange move of seed 000 run with given gains, and what
//! the tuner needs from it: σ from the cycle the gains took effect, and the error over the
//! performance window after the move.
//!
//! The same cutting of a trace serves the live tuner, the offline one (from a recording)
//! and the simulated one, so that all three compute the same update from the same samples.

use std::ops::Range;

use control::any_law::IsmcSpec;
use control::ismc::IsmcGains;
use control::ismc::wafer_exchange::WaferExchange;
use control::models::StageModelFile;
use ipc_types::{TraceSample, trace_flags};

/// What one experiment measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// The gains it ran with.
    pub gains: IsmcGains,
    /// The daemon's version of those gains (0 in simulation).
    pub version: u64,
    /// The cycle they took effect: sample 0 of `sigma` and `e`.
    pub first_cycle: u64,
    /// σ from `first_cycle` to the end of the window.
    pub sigma: Vec<f64>,
    /// e over the same samples, m.
    pub e: Vec<f64>,
    /// The performance window, as indices into `sigma` and `e`.
    pub window: Range<usize>,
}

impl Measured {
    /// The error over the window.
    pub fn window_error(&self) -> &[f64] {
        &self.e[self.window.clone()]
    }
}

/// Runs experiments: on the machine over IPC, or in simulation.
pub trait Experiment {
    /// Runs the experiment with `gains`.
    fn run(&mut self, gains: IsmcGains) -> Result<Measured, String>;

    /// Ends the session with its best gains (`cost` their J): on the machine, offered, and
    /// committed if `commit`, else the committed ones back; what is in force, in words.
    /// Nothing for a simulation.
    fn conclude(
        &mut self,
        _best: IsmcGains,
        _cost: f64,
        _commit: bool,
    ) -> Result<Option<String>, String> {
        Ok(None)
    }
}

/// Why a trace does not (yet) hold an experiment.
#[derive(Debug, Clone, PartialEq)]
pub enum CutError {
    /// The experiment did not run as its gains alone would have it (trace samples lost, or
    /// a command not applied as computed): it must be run again.
    Disturbed(String),
    /// The trace is whole but not an experiment of these gains (someone else changed the
    /// gains, or the daemon left Enabled).
    Invalid(String),
    /// The daemon withdrew the trial gains at this cycle (their lease lapsed, or the guard
    /// tripped: its status says which).
    Withdrawn(u64),
    /// The trace stops before the end of the window.
    Incomplete(&'static str),
}

impl std::fmt::Display for CutError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CutError::Disturbed(m) | CutError::Invalid(m) => f.write_str(m),
            CutError::Withdrawn(c) => write!(f, "the daemon withdrew the trial gains at cycle {c}"),
            CutError::Incomplete(m) => f.write_str(m),
        }
    }
}

/// Drops the records that later ones of the same cycle supersede.
pub fn drop_superseded(samples: &mut Vec<TraceSample>) {
    samples.dedup_by(|later, earlier| {
        let s = later.supersedes(earlier);
        if s {
            *earlier = *later;
        }
        s
    });
}

/// What the validity rule allows a run: when a command came too late and how much force
/// the commands not applied as computed may leave the plant with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rule {
    /// The loop's sample time, s.
    pub period_s: f64,
    /// A command written later than this after its sample's latch missed its period: the
    /// plant held the one before (`None` in lockstep, where the plant waits for it).
    pub late_after_ns: Option<u64>,
    /// The force impulse, N·s, that commands not applied as computed may leave the plant
    /// with: [`FORCE_ERROR_OF_MOMENTUM`] of the experiment's momentum, m·v (for a plant
    /// whose command is a voltage, m is the command per acceleration, 1/K̄ in V·s²/m).
    pub force_error_limit_ns: f64,
}

impl Rule {
    /// For a loop of sample time `period_s` (`plant_waits` in lockstep) whose experiment
    /// moves a stage of `mass_kg` at up to `velocity_mps`.
    pub fn new(period_s: f64, plant_waits: bool, mass_kg: f64, velocity_mps: f64) -> Self {
        Self {
            period_s,
            late_after_ns: (!plant_waits).then(|| (period_s * 1e9).round() as u64),
            force_error_limit_ns: FORCE_ERROR_OF_MOMENTUM * mass_kg * velocity_mps,
        }
    }
}

/// Where the experiment's move goes and how long its window is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// The move's end, m.
    pub target_m: f64,
    /// Samples in the performance window.
    pub window_len: usize,
    /// What the validity rule allows.
    pub rule: Rule,
}

/// The share of the experiment's momentum that commands not applied as computed may add up
/// to before it no longer counts.
pub const FORCE_ERROR_OF_MOMENTUM: f64 = 1e-4;

impl Shape {
    /// The shape of `exp` on a loop of sample time `period_s` driving a stage of `mass_kg`;
    /// `plant_waits` in lockstep.
    pub fn of(exp: &WaferExchange, period_s: f64, plant_waits: bool, mass_kg: f64) -> Self {
        Self {
            target_m: exp.distance_m,
            window_len: exp.window_samples(period_s),
            rule: Rule::new(period_s, plant_waits, mass_kg, exp.limits.velocity_mps),
        }
    }
}

/// The validity rule of an experiment, beside sequence, gains version and state: the force
/// the plant felt against the one the law computed. A cycle the loop missed, or whose
/// command came later than its period, left the plant on the command before for a period;
/// the impulse of that difference is what the gains did not cause. The experiment counts
/// while the summed impulse stays within `Rule::force_error_limit_ns`, 0.01 % of the move's
/// momentum: at rest a miss costs a few µN·s (the held command differs by the noise), in a
/// jerk phase m·j·T² (5.5 mN·s for the wafer stage at 5 kHz), so the VM's frequent short
/// misses pass and two in the jerk phases do; a held command through a host stall during
/// the move (the 37 cycles that cost 5× the clean J: some N·s) does not.
struct ForceError {
    limit_ns: f64,
    period_s: f64,
    late_after_ns: Option<u64>,
    /// The command the plant felt last cycle.
    applied: Option<f64>,
    sum_ns: f64,
}

impl ForceError {
    fn new(rule: &Rule) -> Self {
        Self {
            limit_ns: rule.force_error_limit_ns,
            period_s: rule.period_s,
            late_after_ns: rule.late_after_ns,
            applied: None,
            sum_ns: 0.0,
        }
    }

    /// Adds cycle `s`; why the experiment no longer counts, if it does not.
    fn add(&mut self, s: &TraceSample) -> Result<(), String> {
        let computed = s.u_ff_n + s.u_fb_n + s.u_sw_n;
        let late = self
            .late_after_ns
            .is_some_and(|l| u64::from(s.command_delay_ns) > l);
        let error_n = if s.flags & trace_flags::BAD_SAMPLE != 0 {
            return Err(format!(
                "cycle {}: no good sample; the command was held",
                s.cycle
            ));
        } else if s.flags & trace_flags::MISSED != 0 {
            // Traced with the command the plant held.
            (computed - s.u_n).abs()
        } else if late {
            self.applied.map_or(0.0, |held| (computed - held).abs())
        } else {
            0.0
        };
        self.applied = Some(s.u_n);
        self.sum_ns += error_n * self.period_s;
        if self.sum_ns > self.limit_ns {
            return Err(format!(
                "cycle {}: commands not applied as computed (missed or late) left the plant with {:.2} mN·s the law did not command, past the {:.2} mN·s allowed ({} % of the move's momentum)",
                s.cycle,
                self.sum_ns * 1e3,
                self.limit_ns * 1e3,
                FORCE_ERROR_OF_MOMENTUM * 100.0
            ));
        }
        Ok(())
    }
}

/// The validity rule, cycle by cycle from the first cycle of the gains `version`: every
/// cycle there, of that version, Enabled, the trial not withdrawn, and the commands the
/// plant did not get as computed within the rule's force error ([`ForceError`]).
struct Valid {
    next: u64,
    version: u64,
    force_error: ForceError,
}

impl Valid {
    fn new(first_cycle: u64, version: u64, rule: &Rule) -> Self {
        Self {
            next: first_cycle,
            version,
            force_error: ForceError::new(rule),
        }
    }

    fn check(&mut self, s: &TraceSample) -> Result<(), CutError> {
        let version = self.version;
        if s.cycle != self.next {
            return Err(CutError::Disturbed(format!(
                "trace samples lost: cycle {} follows {}",
                s.cycle,
                self.next - 1
            )));
        }
        self.next += 1;
        if s.flags & trace_flags::REVERTED != 0 {
            return Err(CutError::Withdrawn(s.cycle));
        }
        if s.gains_version != version {
            return Err(CutError::Invalid(format!(
                "cycle {} ran with gains version {}, not {version}: someone else changed the gains",
                s.cycle, s.gains_version
            )));
        }
        if s.state != ipc_types::ServoState::Enabled as u32 {
            return Err(CutError::Invalid(format!(
                "the daemon was not Enabled at cycle {} (see its status)",
                s.cycle
            )));
        }
        self.force_error.add(s).map_err(CutError::Disturbed)
    }
}

/// Cuts one experiment out of the trace: `samples` start at the first sample of the gains
/// `version`, one per cycle; the experiment is the first move that starts after that (it
/// must end at the shape's target), and its window the `window_len` samples from the first
/// one at rest at the move's end. It counts only if every cycle from the first to the end
/// of the window passes the validity rule ([`Valid`]).
pub fn cut(
    samples: &[TraceSample],
    gains: IsmcGains,
    version: u64,
    shape: Shape,
) -> Result<Measured, CutError> {
    let window_len = shape.window_len;
    let first = samples
        .first()
        .ok_or(CutError::Incomplete("no trace samples"))?;
    let idle_profile = first.profile_start_cycle;
    // Without a move the gains were never an experiment (the best gains left in force at the
    // end of a session): that, not what the host did to them, is what to say.
    if samples
        .iter()
        .all(|s| s.profile_start_cycle == idle_profile)
    {
        return Err(CutError::Incomplete(
            "no move started after the gains took effect",
        ));
    }
    // Where the move starts (its profile's start cycle appears), has moved, and is at rest.
    let (mut started, mut moved, mut end) = (false, false, None);
    let mut valid = Valid::new(first.cycle, version, &shape.rule);
    for (i, s) in samples.iter().enumerate() {
        valid.check(s)?;
        let at_rest = s.v_mps == 0.0 && s.a_mps2 == 0.0;
        started |= s.profile_start_cycle != idle_profile;
        moved |= started && !at_rest;
        if moved && at_rest && end.is_none() {
            if s.r_m != shape.target_m {
                return Err(CutError::Invalid(format!(
                    "the move went to {} m, not to the experiment's {} m",
                    s.r_m, shape.target_m
                )));
            }
            end = Some(i);
        }
        if end.is_some_and(|e| i + 1 == e + window_len) {
            let e = end.unwrap_or_default();
            return Ok(Measured {
                gains,
                version,
                first_cycle: first.cycle,
                sigma: samples[..=i].iter().map(|s| s.sliding).collect(),
                e: samples[..=i].iter().map(|s| s.e_m).collect(),
                window: e..i + 1,
            });
        }
    }
    Err(CutError::Incomplete(match (moved, end) {
        (false, _) => "no move started after the gains took effect",
        (true, None) => "the move did not end within the trace",
        (true, Some(_)) => "the trace ends inside the performance window",
    }))
}

/// A scan experiment cut from the trace, from the law's reset: what a law whose
/// sensitivities need its whole state (PFVSTA's fractional memory) is tuned from.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanCut {
    /// The cycle of sample 0, the law's first after its reset (the first Enabled one).
    pub law_start_cycle: u64,
    /// The index of the first sample of the gains tried.
    pub first_tried: usize,
    /// r − y the law saw, m, from the reset to the end of the scan.
    pub e_m: Vec<f64>,
    /// The law's s, m/s.
    pub sliding: Vec<f64>,
    /// The reference acceleration, m/s².
    pub accel_mps2: Vec<f64>,
    /// The scan's moving samples (A/D and constant velocity: the tuner's cost window,
    /// `control::sta::tuning`), as indices.
    pub window: Vec<usize>,
}

/// Cuts a scan out of the trace: `samples` run from before the law's reset (a disable and
/// an enable) past the end of the first scan that starts at or after `first_tried_cycle`,
/// the first cycle of gains `version`. Every cycle from the reset to the gains' first is
/// there and Enabled (the law's state is known), and from there to the scan's end the
/// validity rule holds, with `rule_at` the rule for the scan's peak velocity.
pub fn cut_scan(
    samples: &[TraceSample],
    first_tried_cycle: u64,
    version: u64,
    rule_at: impl Fn(f64) -> Rule,
) -> Result<ScanCut, CutError> {
    let enabled = |s: &TraceSample| s.state == ipc_types::ServoState::Enabled as u32;
    let Some(tried) = samples.iter().position(|s| s.cycle == first_tried_cycle) else {
        return Err(match samples.last() {
            Some(s) if s.cycle > first_tried_cycle => CutError::Disturbed(format!(
                "the trace sample of cycle {first_tried_cycle} was lost"
            )),
            _ => CutError::Incomplete("the trace has not reached the gains' first cycle"),
        });
    };
    let mut start = tried;
    while start > 0 && enabled(&samples[start - 1]) {
        if samples[start - 1].cycle + 1 != samples[start].cycle {
            return Err(CutError::Disturbed(format!(
                "trace samples lost before the gains' first cycle: cycle {} follows {}",
                samples[start].cycle,
                samples[start - 1].cycle
            )));
        }
        start -= 1;
    }
    if start == 0 || !enabled(&samples[start]) {
        return Err(CutError::Invalid(format!(
            "the trace shows no reset of the law (a disable and an enable) before cycle {first_tried_cycle}: tune this law with --reset-law"
        )));
    }
    let run = &samples[start..];
    let idle_profile = samples[tried].profile_start_cycle;
    let peak_velocity = run.iter().map(|s| s.v_mps.abs()).fold(0.0, f64::max);
    let mut valid = Valid::new(first_tried_cycle, version, &rule_at(peak_velocity));
    let mut window = Vec::new();
    let mut started = false;
    for (i, s) in run.iter().enumerate().skip(tried - start) {
        valid.check(s)?;
        started |= s.profile_start_cycle != idle_profile;
        let active = s.flags & (trace_flags::PROFILE_ACTIVE | trace_flags::MISSED) != 0;
        if started && !active {
            let column = |f: fn(&TraceSample) -> f64| run[..i].iter().map(f).collect();
            return Ok(ScanCut {
                law_start_cycle: run[0].cycle,
                first_tried: tried - start,
                e_m: column(|s| s.e_m),
                sliding: column(|s| s.sliding),
                accel_mps2: column(|s| s.a_mps2),
                window,
            });
        }
        if started && (s.v_mps != 0.0 || s.a_mps2 != 0.0) {
            window.push(i);
        }
    }
    Err(CutError::Incomplete(match started {
        false => "no scan started after the gains took effect",
        true => "the scan did not end within the trace",
    }))
}

/// The model knowledge of the tuner: the stage model and the ISMC law the daemon runs.
#[derive(Debug, Clone)]
pub struct LawKnowledge {
    /// The stage model (plant, C_fb, mass, sample time).
    pub model: StageModelFile,
    /// The law (its κ, ε are the configured ones; the tuner's are its own).
    pub spec: IsmcSpec,
}

impl LawKnowledge {
    /// The shipped seed-000 model and the default ISMC (SMC mode, δ = 3, BDF2).
    pub fn shipped() -> Self {
        Self {
            model: control::models::seed000(),
            spec: IsmcSpec {
                mode: control::ismc::IsmcMode::Smc,
                kappa: 40.0,
                eps: 0.02,
                ff_delay: 3,
                derivative: control::ismc::Derivative::Bdf2,
            },
        }
    }

    /// The κ/ε above which the loop inside the boundary layer is unstable (chatters), from
    /// the models (`control::ismc::stability`), for commands that reach the plant
    /// `command_delay_s` after each sample (0 for the sample-aligned loop); `None` if no
    /// boundary-layer gain is stable.
    pub fn kappa_over_eps_limit(&self, command_delay_s: f64) -> Result<Option<f64>, String> {
        control::ismc::stability::kappa_over_eps_limit(
            &self.model,
            self.spec.derivative,
            command_delay_s,
        )
        .map_err(|e| e.0)
    }

    /// From the text of a servo-daemon config (its `[law]` and `[model]`); `dir` resolves
    /// a relative model file.
    pub fn from_daemon_config(text: &str, dir: &std::path::Path) -> Result<Self, String> {
        let cfg =
            servo_daemon::config::parse(text, "daemon config", dir).map_err(|e| e.to_string())?;
        match (cfg.file.law, cfg.model) {
            (control::any_law::LawSpec::Ismc(spec), Some(model)) => Ok(Self { model, spec }),
            (law, _) => Err(format!(
                "the daemon runs {}: only ISMC has gains to tune",
                law.name()
            )),
        }
    }
}

/// The experiment in the in-process simulation (`control::ismc::wafer_exchange`): the same move,
/// disturbance and noise as the plant emulator's wafer-stage config.
pub struct Simulated {
    /// The model and law.
    pub knowledge: LawKnowledge,
    /// The experiment.
    pub exp: WaferExchange,
}

impl Experiment for Simulated {
    fn run(&mut self, gains: IsmcGains) -> Result<Measured, String> {
        let spec = IsmcSpec {
            kappa: gains.kappa(),
            eps: gains.eps(),
            ..self.knowledge.spec
        };
        let mut law = spec
            .build(&self.knowledge.model)
            .map_err(|e| e.to_string())?;
        let run = self.exp.run(&self.knowledge.model, &mut law);
        Ok(Measured {
            gains,
            version: 0,
            first_cycle: 0,
            sigma: run.trace.sliding,
            e: run.trace.e_m,
            window: run.window_start..run.window_end,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The simulated run as the daemon would have traced it, gains version 7 from cycle 1000.
    fn traced(exp: &WaferExchange, gains: IsmcGains) -> (Measured, Vec<TraceSample>) {
        let mut sim = Simulated {
            knowledge: LawKnowledge::shipped(),
            exp: *exp,
        };
        let m = sim.run(gains).unwrap();
        let run = exp.run(
            &sim.knowledge.model,
            &mut IsmcSpec {
                kappa: gains.kappa(),
                eps: gains.eps(),
                ..sim.knowledge.spec
            }
            .build(&sim.knowledge.model)
            .unwrap(),
        );
        let start = exp.schedule(sim.knowledge.model.period_s()).start_k;
        let t = &run.trace;
        let samples = (0..t.e_m.len())
            .map(|k| TraceSample {
                cycle: 1000 + k as u64,
                timestamp_ns: 0,
                r_m: t.r_m[k],
                v_mps: t.v_mps[k],
                a_mps2: t.a_mps2[k],
                y_m: t.y_meas_m[k],
                e_m: t.e_m[k],
                sliding: t.sliding[k],
                u_ff_n: t.u_ff_n[k],
                u_fb_n: t.u_fb_n[k],
                u_sw_n: t.u_sw_n[k],
                u_n: t.u_n[k],
                gains_version: 7,
                profile_start_cycle: if (k as u64) < start { 40 } else { 1000 + start },
                state: ipc_types::ServoState::Enabled as u32,
                flags: 0,
                wake_ns: 0,
                command_delay_ns: 0,
                u_exc_n: 0.0,
            })
            .collect();
        (m, samples)
    }

    #[test]
    fn cutting_the_trace_finds_the_window_the_simulation_defines() {
        let exp = WaferExchange::default();
        let gains = IsmcGains::new(100.0, 0.005).unwrap();
        let (sim, samples) = traced(&exp, gains);
        let cut = cut(&samples, gains, 7, Shape::of(&exp, 2e-4, false, 40.0)).unwrap();
        assert_eq!(cut.window, sim.window);
        assert_eq!(cut.sigma, sim.sigma);
        assert_eq!(cut.window_error(), sim.window_error());
        assert_eq!((cut.version, cut.first_cycle), (7, 1000));
    }

    #[test]
    fn a_gap_a_foreign_version_or_a_short_trace_is_told_apart() {
        let exp = WaferExchange::default();
        let gains = IsmcGains::new(100.0, 0.005).unwrap();
        let (_, samples) = traced(&exp, gains);
        let n = Shape::of(&exp, 2e-4, false, 40.0);
        let mut gap = samples.clone();
        gap.remove(3000);
        assert!(matches!(
            cut(&gap, gains, 7, n),
            Err(CutError::Disturbed(_))
        ));
        let mut foreign = samples.clone();
        foreign[3000].gains_version = 8;
        assert!(matches!(
            cut(&foreign, gains, 7, n),
            Err(CutError::Invalid(_))
        ));
        let short = &samples[..samples.len() - 1];
        assert_eq!(
            cut(short, gains, 7, n),
            Err(CutError::Incomplete(
                "the trace ends inside the performance window"
            ))
        );
        let elsewhere = Shape { target_m: 0.1, ..n };
        assert!(matches!(
            cut(&samples, gains, 7, elsewhere),
            Err(CutError::Invalid(_))
        ));
        assert_eq!(
            cut(&samples[..100], gains, 7, n),
            Err(CutError::Incomplete(
                "no move started after the gains took effect"
            ))
        );
        // Gains left in force at the end of a session, the host stalling under them: still
        // not an experiment, rather than a disturbed one.
        let mut last = samples[..100].to_vec();
        last[50].flags |= trace_flags::BAD_SAMPLE;
        assert_eq!(
            cut(&last, gains, 7, n),
            Err(CutError::Incomplete(
                "no move started after the gains took effect"
            ))
        );
    }

    #[test]
    fn commands_not_applied_as_computed_count_by_the_force_they_left_the_plant_with() {
        let exp = WaferExchange::default();
        let gains = IsmcGains::new(100.0, 0.005).unwrap();
        let (_, samples) = traced(&exp, gains);
        let n = Shape::of(&exp, 2e-4, false, 40.0);
        // 1e-4 · m·v = 1e-4 · 40 kg · 1 m/s = 4 mN·s.
        assert!((n.rule.force_error_limit_ns - 4e-3).abs() < 1e-12);
        let held = |s: &mut TraceSample, u: f64| {
            s.flags |= trace_flags::MISSED;
            s.u_n = u;
        };
        // Missed at rest (the integrator settled on f_d): the held command differs by the
        // noise; any number of them pass.
        let mut rest = samples.clone();
        for i in (1500..2300).step_by(40) {
            let u = rest[i - 1].u_n;
            held(&mut rest[i], u);
        }
        let r = cut(&rest, gains, 7, n);
        assert!(r.is_ok(), "{r:?}");
        // Held 30 N off through a stall of 5 cycles: 30 mN·s, the experiment does not count.
        let mut stall = samples.clone();
        for s in &mut stall[100..105] {
            let u = s.u_n + 30.0;
            held(s, u);
        }
        let e = cut(&stall, gains, 7, n).unwrap_err();
        assert!(
            matches!(&e, CutError::Disturbed(m) if m.starts_with("cycle 1100: commands not applied")),
            "{e}"
        );
        // A late command: the plant felt the one before for the period.
        let mut late = samples.clone();
        late[10].command_delay_ns = 200_001;
        late[10].u_ff_n += 30.0;
        late[10].u_n += 30.0;
        assert!(matches!(
            cut(&late, gains, 7, n),
            Err(CutError::Disturbed(_))
        ));
        // In lockstep the plant waits for its command: none is late; on time is on time.
        assert!(cut(&late, gains, 7, Shape::of(&exp, 2e-4, true, 40.0)).is_ok());
        late[10].command_delay_ns = 200_000;
        assert!(cut(&late, gains, 7, n).is_ok());
        // A bad sample held the command where the law's output is unknown.
        let mut bad = samples.clone();
        bad[10].flags |= trace_flags::BAD_SAMPLE;
        assert!(matches!(
            cut(&bad, gains, 7, n),
            Err(CutError::Disturbed(_))
        ));
    }
}
