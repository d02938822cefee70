//! One tuning experiment: the wafer-exchange move of seed 000 run with given gains, and what
//! the tuner needs from it: σ from the cycle the gains took effect, and the error over the
//! performance window after the move.
//!
//! The same cutting of a trace serves the live tuner, the offline one (from a recording)
//! and the simulated one, so that all three compute the same update from the same samples.

use std::ops::Range;

use control::any_law::IsmcSpec;
use control::ismc::IsmcGains;
use control::models::StageModelFile;
use control::wafer_exchange::WaferExchange;
use ipc_types::TraceSample;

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
}

/// Why a trace does not (yet) hold an experiment.
#[derive(Debug, Clone, PartialEq)]
pub enum CutError {
    /// Samples are missing: the experiment must be run again.
    Gap(String),
    /// The trace is whole but not an experiment of these gains (someone else changed the
    /// gains, or the daemon left Enabled).
    Invalid(String),
    /// The trace stops before the end of the window.
    Incomplete(&'static str),
}

impl std::fmt::Display for CutError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CutError::Gap(m) | CutError::Invalid(m) => f.write_str(m),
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

/// Where the experiment's move goes and how long its window is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// The move's end, m.
    pub target_m: f64,
    /// Samples in the performance window.
    pub window_len: usize,
}

impl Shape {
    /// The shape of `exp` on a loop of sample time `period_s`.
    pub fn of(exp: &WaferExchange, period_s: f64) -> Self {
        Self {
            target_m: exp.distance_m,
            window_len: exp.window_samples(period_s),
        }
    }
}

/// Cuts one experiment out of the trace: `samples` start at the first sample of the gains
/// `version`, one per cycle; the experiment is the first move that starts after that (it
/// must end at the shape's target), and its window the `window_len` samples from the first
/// one at rest at the move's end.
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
    // Where the move starts (its profile's start cycle appears), has moved, and is at rest.
    let (mut started, mut moved, mut end) = (false, false, None);
    for (i, s) in samples.iter().enumerate() {
        if s.cycle != first.cycle + i as u64 {
            return Err(CutError::Gap(format!(
                "trace gap: cycle {} follows {}",
                s.cycle,
                first.cycle + i as u64 - 1
            )));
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
    /// the models (`control::ismc_stability`); `None` if no boundary-layer gain is stable.
    pub fn kappa_over_eps_limit(&self) -> Result<Option<f64>, String> {
        let m = &self.model;
        Ok(control::ismc_stability::boundary_layer_gain_limit(
            &m.plant(),
            &m.controller(),
            m.mass_kg(),
            self.spec.derivative,
            1e9,
        )
        .map_err(|e| e.0)?
        .map(|l| l.max_kappa_over_eps))
    }

    /// From the text of a servo-daemon config (its `[law]` and `[model]`); `dir` resolves
    /// a relative model file.
    pub fn from_daemon_config(text: &str, dir: &std::path::Path) -> Result<Self, String> {
        #[derive(serde::Deserialize)]
        struct Model {
            file: Option<std::path::PathBuf>,
        }
        #[derive(serde::Deserialize)]
        struct Daemon {
            law: control::any_law::LawSpec,
            model: Option<Model>,
        }
        let d: Daemon = toml::from_str(text).map_err(|e| format!("daemon config: {e}"))?;
        let control::any_law::LawSpec::Ismc(spec) = d.law else {
            return Err(format!(
                "the daemon runs {}: only ISMC has gains to tune",
                d.law.name()
            ));
        };
        let model = match d.model.and_then(|m| m.file) {
            Some(f) => {
                let p = dir.join(f);
                let text = std::fs::read_to_string(&p)
                    .map_err(|e| format!("model file {}: {e}", p.display()))?;
                StageModelFile::from_json(&text).map_err(|e| e.to_string())?
            }
            None => control::models::seed000(),
        };
        Ok(Self { model, spec })
    }
}

/// The experiment in the in-process simulation (`control::wafer_exchange`): the same move,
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
            kappa: gains.kappa,
            eps: gains.eps,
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
                kappa: gains.kappa,
                eps: gains.eps,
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
            })
            .collect();
        (m, samples)
    }

    #[test]
    fn cutting_the_trace_finds_the_window_the_simulation_defines() {
        let exp = WaferExchange::default();
        let gains = IsmcGains::new(100.0, 0.005).unwrap();
        let (sim, samples) = traced(&exp, gains);
        let cut = cut(&samples, gains, 7, Shape::of(&exp, 2e-4)).unwrap();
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
        let n = Shape::of(&exp, 2e-4);
        let mut gap = samples.clone();
        gap.remove(3000);
        assert!(matches!(cut(&gap, gains, 7, n), Err(CutError::Gap(_))));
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
    }
}
