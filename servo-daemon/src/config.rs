//! The daemon's configuration: TOML parsed into typed structs and checked once, here. An
//! invalid value is refused with the file, the key and the reason in one line; nothing
//! downstream checks again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use control::any_law::{AnyLaw, LawSpec};
use control::guard::GuardLimits;
use control::ismc::IsmcGains;
use control::law_params::{CheckedParams, LawParams};
use control::models::StageModelFile;
use control::profile::MoveLimits;
use control::scan::{ScanProfile, ScanSpec};
use control::show::short;
use ipc_types::{LawKind, LawMode};
use serde::Deserialize;
pub use servo_rt::config_error::ConfigError;

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// Axis served; part of every service name.
    pub axis: String,
    /// Loop rate, Hz (5 kHz by default, at most 20 kHz).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// The control law and its parameters: any law of `control`, tagged by `law`
    /// (`ismc` with its `mode` pd/pid/smc, `pfvsta`, `ifvsta`, `fcgsta`, `lvgsta`, `cgsta`,
    /// `vgpid`).
    pub law: LawSpec,
    /// The model files.
    #[serde(default)]
    pub model: ModelSection,
    /// Real-time setup of the loop thread.
    #[serde(default)]
    pub realtime: RealtimeSection,
    /// Sample checks and lockstep timeout.
    pub watchdog: WatchdogSection,
    /// Position, error and command limits.
    pub limits: LimitsSection,
    /// The range live gain updates must stay in.
    #[serde(default)]
    pub gain_envelope: GainEnvelope,
    /// Trial gains: their lease and their guard.
    #[serde(default)]
    pub tuning: TuningSection,
    /// What the loop outputs when not Enabled.
    #[serde(default)]
    pub safe: SafeSection,
    /// Where the setpoint comes from.
    #[serde(default)]
    pub setpoint: SetpointSection,
    /// Named move profiles (`default` is used when a move names none).
    pub profiles: BTreeMap<String, ProfileSection>,
    /// Named scans (`tuner-client scan --profile NAME`): forth and back from the setpoint,
    /// as seed 002's Fig. 6a.
    #[serde(default)]
    pub scans: BTreeMap<String, ScanSpec>,
    /// The envelope of identification excitations (`tuner-client identify`); none allowed
    /// without it.
    #[serde(default)]
    pub excitation: crate::excitation::ExcitationSection,
}

fn default_rate() -> f64 {
    5000.0
}

/// Model files.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// A stage model file (relative to the config file); the shipped seed-000 file if absent.
    pub file: Option<PathBuf>,
}

/// Real-time setup.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSection {
    /// CPU core the loop thread is pinned to (none: not pinned).
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1-99 (none: SCHED_OTHER).
    pub priority: Option<u8>,
    /// mlockall and pre-fault the stack.
    #[serde(default = "yes")]
    pub lock_memory: bool,
    /// What paces the loop in realtime: `plant` (wake on each sample: the plant side owns
    /// the clock, as an emulator, a bus cycle or a sync signal does) or `timer` (the loop's
    /// own absolute-time timer, for I/O that the loop polls). `servo-daemon --clock`
    /// overrides it.
    #[serde(default)]
    pub clock: ClockSetting,
    /// Following the plant: how the loop waits for a sample: `poll` (sleep until just before
    /// it is due, then busy-poll: the lowest latency, measured in `bench/servo-bench`) or
    /// `event` (block on the plant's sample event: no spinning, a kernel wake-up later).
    #[serde(default)]
    pub wake: WakeSetting,
    /// Following the plant with `wake = "poll"`: start polling for a sample this long before
    /// it is due, µs (default: a quarter period, at most 50 µs).
    pub wake_early_us: Option<u64>,
    /// Waiting for a sample (following the plant: after the early wake-up; lockstep): busy-poll
    /// this long before sleeping between polls, µs.
    #[serde(default = "default_spin")]
    pub poll_spin_us: u64,
    /// Then sleep this long between polls, µs.
    #[serde(default = "default_sleep")]
    pub poll_sleep_us: u64,
}

impl Default for RealtimeSection {
    fn default() -> Self {
        Self {
            cpu: None,
            priority: None,
            lock_memory: true,
            clock: ClockSetting::default(),
            wake: WakeSetting::default(),
            wake_early_us: None,
            poll_spin_us: default_spin(),
            poll_sleep_us: default_sleep(),
        }
    }
}

/// The realtime clock of the config.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockSetting {
    /// Follow the plant's samples.
    #[default]
    Plant,
    /// The loop's own timer.
    Timer,
}

/// How the loop following the plant waits for a sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeSetting {
    /// Sleep until just before the sample is due, then busy-poll.
    #[default]
    Poll,
    /// Block on the plant's sample event.
    Event,
}

fn yes() -> bool {
    true
}

fn default_spin() -> u64 {
    50
}

fn default_sleep() -> u64 {
    5
}

/// Sample watchdog.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogSection {
    /// Consecutive cycles with a missing, stale, out-of-sequence or non-finite sample that
    /// are tolerated (the command is held); one more faults the loop.
    pub max_bad_cycles: u32,
    /// A sample older than this when the loop reads it is stale, µs.
    pub max_sample_age_us: u64,
    /// Lockstep: how long the loop waits for the next sample before it counts it missing, ms.
    #[serde(default = "default_lockstep_timeout")]
    pub lockstep_timeout_ms: u64,
}

fn default_lockstep_timeout() -> u64 {
    100
}

/// Limits; passing one faults the loop.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsSection {
    /// |measured position| allowed, m.
    pub position_m: f64,
    /// |tracking error| allowed, m.
    pub error_m: f64,
    /// |command| allowed, N.
    pub command_n: f64,
}

/// The envelope live gain updates must stay in: ISMC's κ and ε by their own keys, any other
/// law's parameters by `ranges` (a key left out has its default: a PFVSTA config needs no κ).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GainEnvelope {
    /// Smallest κ, N.
    pub kappa_min: f64,
    /// Largest κ, N.
    pub kappa_max: f64,
    /// Smallest ε, m/s.
    pub eps_min: f64,
    /// Largest ε, m/s.
    pub eps_max: f64,
    /// κ/ε may go up to this multiple of the boundary-layer stability limit of the model
    /// (ISMC; `control::ismc::stability`). Past the limit the loop inside the boundary layer
    /// is unstable and chatters; a little past it the chatter is small (the tuner's optimum
    /// on the seed-000 stage lies at ≈ 1.6× the limit), far past it the command rings at
    /// hundreds of N. Default 8 (see [`default_limit_margin`]).
    #[serde(default = "default_limit_margin")]
    pub kappa_over_eps_margin: f64,
    /// The limit of the model, N·s/m, computed at load (not a key of the file).
    #[serde(skip)]
    pub kappa_over_eps_limit: Option<f64>,
    /// `[gain_envelope.ranges]`: `name = [min, max]` for a parameter of a law other than
    /// ISMC (`h1_base = [0.0, 500.0]`). A parameter without a range keeps its configured
    /// value.
    #[serde(default)]
    pub ranges: BTreeMap<String, [f64; 2]>,
}

/// Fig. 5's tuning region (κ ≤ 150 N, ε ≥ 0.001 m/s) reaches 6.5× the seed-000 limit, and the
/// tuner does not know the daemon's bound: the default leaves that region open and refuses
/// what is far past it (the 216× of κ = 500, ε = 1e-4).
fn default_limit_margin() -> f64 {
    8.0
}

/// Trial gains (a tuning session's): the longest lease and the guard that withdraws them
/// before the daemon's own limits would fault the axis.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TuningSection {
    /// Longest lease a tuner may hold trial gains under, ms.
    #[serde(default = "default_lease_max")]
    pub lease_max_ms: u32,
    /// The guard band of |e|, m (default: a tenth of `limits.error_m`); below the error limit.
    pub guard_error_m: Option<f64>,
    /// The chatter limit: RMS of the switching force's first difference over the window, N
    /// (default: 3 % of `limits.command_n`; see `control::guard`).
    pub guard_chatter_n: Option<f64>,
    /// The chatter measure's window, cycles.
    #[serde(default = "default_guard_window")]
    pub guard_window_cycles: u32,
}

impl Default for TuningSection {
    fn default() -> Self {
        Self {
            lease_max_ms: default_lease_max(),
            guard_error_m: None,
            guard_chatter_n: None,
            guard_window_cycles: default_guard_window(),
        }
    }
}

fn default_lease_max() -> u32 {
    10_000
}

fn default_guard_window() -> u32 {
    10
}

/// Whether a set of gains may go past the κ/ε stability bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StabilityBound {
    /// Refuse gains past it.
    Enforce,
    /// Take them: the operator asked for it (`gains set --past-stability-limit`).
    Override,
}

impl StabilityBound {
    /// `Override` where the operator overrode the bound (a request's flag, a commit made so).
    pub fn overridden(yes: bool) -> Self {
        match yes {
            true => StabilityBound::Override,
            false => StabilityBound::Enforce,
        }
    }
}

/// Gains outside the envelope, or not gains at all: one line for the person who asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{why}")]
pub struct GainsRefused {
    /// The parameter at fault (`kappa`, `h1_base`).
    pub key: &'static str,
    /// Why.
    pub why: String,
    /// Inside the envelope but past the κ/ε stability bound: a live set may override it.
    pub past_bound: bool,
}

impl GainsRefused {
    /// The answer to a live `gains set`: short enough for the reply's 120 bytes, so that
    /// the operator reads the reason and what to do whole.
    pub fn reply(&self) -> String {
        if self.past_bound {
            format!("refused: {}; --past-stability-limit overrides", self.why)
        } else {
            format!("refused: {}; the running gains stay", self.why)
        }
    }

    /// The same reason for a config file, which has no override.
    pub fn in_config(&self) -> String {
        if self.past_bound {
            format!(
                "{}: the loop would chatter (raise gain_envelope.kappa_over_eps_margin to allow it)",
                self.why
            )
        } else {
            self.why.clone()
        }
    }
}

impl Config {
    /// Following the plant: how long before a sample is due the loop starts polling, ns.
    pub fn wake_early_ns(&self) -> u64 {
        let period_ns = (self.period_s * 1e9).round() as u64;
        self.file
            .realtime
            .wake_early_us
            .map_or((period_ns / 4).min(50_000), |us| us * 1000)
    }
}

impl GainEnvelope {
    /// The one check of ISMC gains, at load and for every live update: the law's own rule
    /// (finite, κ ≥ 0, ε > 0), then the envelope.
    pub fn check(
        &self,
        kappa: f64,
        eps: f64,
        bound: StabilityBound,
    ) -> Result<IsmcGains, GainsRefused> {
        let refuse = |key, why| {
            Err(GainsRefused {
                key,
                why,
                past_bound: false,
            })
        };
        // The law's rule first: "NaN is outside the envelope" would hide what is wrong.
        let gains = IsmcGains::new(kappa, eps).map_err(|e| GainsRefused {
            key: if kappa.is_finite() && kappa >= 0.0 {
                "eps"
            } else {
                "kappa"
            },
            why: e.to_string(),
            past_bound: false,
        })?;
        if !(self.kappa_min..=self.kappa_max).contains(&kappa) {
            return refuse(
                "kappa",
                format!(
                    "kappa {} is outside the gain envelope [{}, {}]",
                    short(kappa),
                    short(self.kappa_min),
                    short(self.kappa_max)
                ),
            );
        }
        if !(self.eps_min..=self.eps_max).contains(&eps) {
            return refuse(
                "eps",
                format!(
                    "eps {} is outside the gain envelope [{}, {}]",
                    short(eps),
                    short(self.eps_min),
                    short(self.eps_max)
                ),
            );
        }
        if let Some(max) = self.kappa_over_eps_max() {
            if bound == StabilityBound::Enforce && kappa / eps > max {
                return Err(GainsRefused {
                    key: "kappa",
                    // Three figures: the reason must fit a reply (see `GainsRefused::reply`).
                    why: format!(
                        "kappa/eps {:.2e} is past the stability bound {:.0} ({}x the limit)",
                        kappa / eps,
                        max,
                        short(self.kappa_over_eps_margin)
                    ),
                    past_bound: true,
                });
            }
        }
        Ok(gains)
    }

    /// The one check of a law's parameters, at load and for every live update: ISMC's by
    /// [`GainEnvelope::check`]; any other law's by its own rules ([`AnyLaw::check`]: a
    /// parameter fixed while it runs keeps its configured value), then `ranges` (a parameter
    /// without one keeps its configured value too).
    pub fn check_params(
        &self,
        configured: &AnyLaw,
        params: LawParams,
        bound: StabilityBound,
    ) -> Result<CheckedParams, GainsRefused> {
        if let (Some(kappa), Some(eps)) = (params.get("kappa"), params.get("eps")) {
            self.check(kappa, eps, bound)?;
        }
        let checked = configured.check(params).map_err(|e| GainsRefused {
            key: e.name,
            why: e.why.to_string(),
            past_bound: false,
        })?;
        if configured.ismc_gains().is_some() {
            return Ok(checked);
        }
        let was = configured.params();
        for ((p, v), (_, v0)) in params.iter().zip(was.iter()) {
            let refuse = |why| {
                Err(GainsRefused {
                    key: p.name,
                    why,
                    past_bound: false,
                })
            };
            match self.ranges.get(p.name) {
                Some(&[min, max]) if !(min..=max).contains(&v) => {
                    return refuse(format!(
                        "{} {} is outside the gain envelope [{}, {}]",
                        p.name,
                        short(v),
                        short(min),
                        short(max)
                    ));
                }
                None if v.to_bits() != v0.to_bits() => {
                    return refuse(format!(
                        "{} has no range in gain_envelope.ranges: it stays at its configured {}",
                        p.name,
                        short(v0)
                    ));
                }
                _ => {}
            }
        }
        Ok(checked)
    }

    /// The ranges against the law: each names a parameter that may change live, is an
    /// interval, and holds the configured value.
    fn check_ranges(&self, law: &AnyLaw) -> Result<(), (String, String)> {
        let params = law.params();
        for (name, &[min, max]) in &self.ranges {
            let key = format!("gain_envelope.ranges.{name}");
            let Some((p, v)) = params.iter().find(|(p, _)| p.name == name) else {
                let names: Vec<_> = params.iter().map(|(p, _)| p.name).collect();
                return Err((
                    key,
                    format!("not a parameter of this law ({})", names.join(", ")),
                ));
            };
            if law.ismc_gains().is_some() {
                return Err((
                    key,
                    "ISMC's envelope is kappa_min, kappa_max, eps_min and eps_max".into(),
                ));
            }
            if let Some(why) = p.fixed {
                return Err((key, format!("{why}; it has no envelope")));
            }
            if !(min.is_finite() && max.is_finite() && min <= max) {
                return Err((
                    key,
                    format!("needs [min, max], finite, min <= max, got [{min}, {max}]"),
                ));
            }
            if !(min..=max).contains(&v) {
                return Err((
                    key,
                    format!("the configured {name} {} is outside it", short(v)),
                ));
            }
        }
        Ok(())
    }

    /// The largest κ/ε taken without an override, N·s/m (none without a model).
    pub fn kappa_over_eps_max(&self) -> Option<f64> {
        self.kappa_over_eps_limit
            .map(|l| l * self.kappa_over_eps_margin)
    }

    /// Whether `gains` are past the bound (taken with an override).
    pub fn past_bound(&self, gains: &IsmcGains) -> bool {
        self.kappa_over_eps_max()
            .is_some_and(|max| gains.kappa() / gains.eps() > max)
    }
}

impl Default for GainEnvelope {
    fn default() -> Self {
        Self {
            kappa_min: 0.0,
            kappa_max: 1e4,
            eps_min: 1e-9,
            eps_max: 1e3,
            kappa_over_eps_margin: default_limit_margin(),
            kappa_over_eps_limit: None,
            ranges: BTreeMap::new(),
        }
    }
}

/// The safe command.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafeSection {
    /// Force output when Disabled or Faulted, N (zero by default).
    #[serde(default)]
    pub command_n: f64,
}

impl Default for SafeSection {
    fn default() -> Self {
        Self { command_n: 0.0 }
    }
}

/// Setpoint source.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetpointSection {
    /// `profile` (moves started by requests) or `stream` (the `setpoint` service).
    #[serde(default)]
    pub source: SetpointSource,
    /// Stream: a setpoint older than this is stale, µs.
    #[serde(default = "default_stream_age")]
    pub stream_max_age_us: u64,
}

impl Default for SetpointSection {
    fn default() -> Self {
        Self {
            source: SetpointSource::Profile,
            stream_max_age_us: default_stream_age(),
        }
    }
}

fn default_stream_age() -> u64 {
    20_000
}

/// Where setpoints come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SetpointSource {
    /// The daemon's profile generator.
    #[default]
    Profile,
    /// The external setpoint stream.
    Stream,
}

/// Limits of a named move profile.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSection {
    /// Peak velocity, m/s.
    pub velocity_mps: f64,
    /// Peak acceleration, m/s².
    pub accel_mps2: f64,
    /// Peak jerk, m/s³.
    pub jerk_mps3: f64,
}

/// The checked configuration, with the objects built from it.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file.
    pub file: FileConfig,
    /// The law, built.
    pub law: AnyLaw,
    /// The stage model the ISMC controller is built on (`None` for the seed-002 laws).
    pub model: Option<StageModelFile>,
    /// Which law, for the status.
    pub law_kind: LawKind,
    /// Its ISMC mode, for the status.
    pub law_mode: LawMode,
    /// Loop period, s (the model's sample time).
    pub period_s: f64,
    /// The named profiles as move limits.
    pub profiles: BTreeMap<String, MoveLimits>,
    /// The named scans, planned.
    pub scans: BTreeMap<String, ScanProfile>,
    /// The guard of trial gains.
    pub guard: GuardLimits,
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// Reads and checks a config file, for this machine.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError(format!("{shown}: cannot read: {e}")))?;
    let cfg = parse(&text, &shown, path.parent().unwrap_or(Path::new(".")))?;
    if let Some(cpu) = cfg.file.realtime.cpu {
        let n = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        if cpu >= n {
            return Err(ConfigError(format!(
                "{shown}: realtime.cpu: this machine has cores 0-{}, got {cpu}",
                n - 1
            )));
        }
    }
    Ok(cfg)
}

/// Checks the text of a config (`shown` names it in errors, `dir` resolves a relative
/// model file): everything but what depends on the machine it runs on, so a tool can read
/// the config a recording carries.
pub fn parse(text: &str, shown: &str, dir: &Path) -> Result<Config, ConfigError> {
    let mut file: FileConfig = toml::from_str(text).map_err(|e| {
        ConfigError(law_error(shown, text).unwrap_or_else(|| toml_error(shown, text, &e)))
    })?;
    let bad = |key: &str, why: String| ConfigError(format!("{shown}: {key}: {why}"));
    ipc_types::validate_axis(&file.axis).map_err(|e| bad("axis", e))?;
    if !(file.rate_hz.is_finite() && (100.0..=20_000.0).contains(&file.rate_hz)) {
        return Err(bad(
            "rate_hz",
            format!("must be between 100 and 20000 Hz, got {}", file.rate_hz),
        ));
    }
    // The envelope first: the configured gains are checked against it.
    let env = &file.gain_envelope;
    if !(env.kappa_min >= 0.0
        && env.kappa_min <= env.kappa_max
        && positive(env.eps_min)
        && env.eps_min <= env.eps_max
        && env.kappa_max.is_finite()
        && env.eps_max.is_finite())
    {
        return Err(bad(
            "gain_envelope",
            "needs 0 <= kappa_min <= kappa_max and 0 < eps_min <= eps_max, all finite".into(),
        ));
    }
    if !positive(env.kappa_over_eps_margin) {
        return Err(bad(
            "gain_envelope.kappa_over_eps_margin",
            format!("must be finite and > 0, got {}", env.kappa_over_eps_margin),
        ));
    }
    let model = match &file.model.file {
        Some(p) => {
            let p = dir.join(p);
            let text = std::fs::read_to_string(&p)
                .map_err(|e| bad("model.file", format!("cannot read {}: {e}", p.display())))?;
            StageModelFile::from_json(&text).map_err(|e| bad("model.file", e.to_string()))?
        }
        None => control::models::seed000(),
    };
    let (law, law_kind, law_mode, period_s, model) = match &file.law {
        LawSpec::Ismc(spec) => {
            let model_rate = 1.0 / model.period_s();
            if ((file.rate_hz - model_rate) / model_rate).abs() > 1e-9 {
                return Err(bad(
                    "rate_hz",
                    format!(
                        "the ISMC controller is discretised at {model_rate} Hz by the model file; rate_hz must match, got {}",
                        file.rate_hz
                    ),
                ));
            }
            file.gain_envelope.kappa_over_eps_limit =
                control::ismc::stability::kappa_over_eps_limit(&model, spec.derivative, 0.0)
                    .map_err(|e| bad("model.file", format!("the κ/ε stability limit: {e}")))?;
            file.gain_envelope
                .check(spec.kappa, spec.eps, StabilityBound::Enforce)
                .map_err(|e| bad(&format!("law.{}", e.key), e.in_config()))?;
            let law = file
                .law
                .build(model.period_s(), Some(&model))
                .map_err(|e| bad("law", e.to_string()))?;
            let mode = match spec.mode {
                control::ismc::IsmcMode::Pd => LawMode::Pd,
                control::ismc::IsmcMode::Pid => LawMode::Pid,
                control::ismc::IsmcMode::Smc => LawMode::Smc,
            };
            (
                law,
                LawKind::Ismc,
                mode,
                model.period_s(),
                Some(model.clone()),
            )
        }
        other => {
            let period_s = 1.0 / file.rate_hz;
            let law = other
                .build(period_s, None)
                .map_err(|e| bad("law", e.to_string()))?;
            (law, law_kind(other), LawMode::None, period_s, None)
        }
    };
    file.gain_envelope
        .check_ranges(&law)
        .map_err(|(key, why)| bad(&key, why))?;
    let rt = &file.realtime;
    if let Some(p) = rt.priority {
        if !(1..=99).contains(&p) {
            return Err(bad(
                "realtime.priority",
                format!("SCHED_FIFO priority must be 1-99, got {p}"),
            ));
        }
    }
    if rt.poll_sleep_us == 0 || rt.poll_sleep_us > 10_000 {
        return Err(bad(
            "realtime.poll_sleep_us",
            format!("must be 1..=10000, got {}", rt.poll_sleep_us),
        ));
    }
    if let Some(early) = rt
        .wake_early_us
        .filter(|&us| us as f64 >= (period_s * 1e6).round())
    {
        return Err(bad(
            "realtime.wake_early_us",
            format!(
                "must be shorter than the period ({} µs), got {}",
                period_s * 1e6,
                early
            ),
        ));
    }
    let w = &file.watchdog;
    if w.max_bad_cycles == 0 {
        return Err(bad(
            "watchdog.max_bad_cycles",
            "must be at least 1: 0 would fault on the first late sample (every host stall)".into(),
        ));
    }
    if w.max_sample_age_us == 0 {
        return Err(bad("watchdog.max_sample_age_us", "must be > 0".into()));
    }
    if w.lockstep_timeout_ms == 0 {
        return Err(bad("watchdog.lockstep_timeout_ms", "must be > 0".into()));
    }
    let l = &file.limits;
    for (key, v) in [
        ("limits.position_m", l.position_m),
        ("limits.error_m", l.error_m),
        ("limits.command_n", l.command_n),
    ] {
        if !positive(v) {
            return Err(bad(key, format!("must be finite and > 0, got {v}")));
        }
    }
    if !(file.safe.command_n.is_finite() && file.safe.command_n.abs() <= l.command_n) {
        return Err(bad(
            "safe.command_n",
            format!(
                "must be finite and within limits.command_n, got {}",
                file.safe.command_n
            ),
        ));
    }
    if file.setpoint.stream_max_age_us == 0 {
        return Err(bad("setpoint.stream_max_age_us", "must be > 0".into()));
    }
    file.excitation
        .check(l.command_n)
        .map_err(|(key, why)| bad(key, why))?;
    let mut profiles = BTreeMap::new();
    for (name, p) in &file.profiles {
        if name.is_empty() || name.len() > 31 {
            return Err(bad(
                &format!("profiles.{name}"),
                "a profile name has 1-31 characters".into(),
            ));
        }
        let limits = MoveLimits {
            velocity_mps: p.velocity_mps,
            accel_mps2: p.accel_mps2,
            jerk_mps3: p.jerk_mps3,
        };
        control::profile::JerkLimitedMove::new(0.0, 1e-3, limits)
            .map_err(|e| bad(&format!("profiles.{name}"), e.to_string()))?;
        profiles.insert(name.clone(), limits);
    }
    if !profiles.contains_key("default") {
        return Err(bad(
            "profiles.default",
            "a profile named default is required".into(),
        ));
    }
    let mut scans = BTreeMap::new();
    for (name, spec) in &file.scans {
        let key = format!("scans.{name}");
        if name.is_empty() || name.len() > 31 {
            return Err(bad(&key, "a scan name has 1-31 characters".into()));
        }
        let scan = ScanProfile::new(*spec).map_err(|e| bad(&key, e.to_string()))?;
        if scan.stroke_m() > file.limits.position_m {
            return Err(bad(
                &key,
                format!(
                    "its stroke {} m is longer than the position limit {} m",
                    scan.stroke_m(),
                    file.limits.position_m
                ),
            ));
        }
        scans.insert(name.clone(), scan);
    }
    let guard = guard_limits(&file.tuning, &file.limits).map_err(|(key, why)| bad(key, why))?;
    Ok(Config {
        file,
        law,
        law_kind,
        law_mode,
        period_s,
        model,
        profiles,
        scans,
        guard,
    })
}

/// The guard of `[tuning]`, checked against the limits it must stay inside.
fn guard_limits(
    t: &TuningSection,
    limits: &LimitsSection,
) -> Result<GuardLimits, (&'static str, String)> {
    if t.lease_max_ms == 0 {
        return Err(("tuning.lease_max_ms", "must be > 0".into()));
    }
    if t.guard_window_cycles == 0 {
        return Err(("tuning.guard_window_cycles", "must be > 0".into()));
    }
    let error_m = t.guard_error_m.unwrap_or(limits.error_m / 10.0);
    if !(positive(error_m) && error_m < limits.error_m) {
        return Err((
            "tuning.guard_error_m",
            format!(
                "must be > 0 and below limits.error_m ({} m), so that the guard acts first; got {error_m}",
                limits.error_m
            ),
        ));
    }
    let chatter_n = t.guard_chatter_n.unwrap_or(0.03 * limits.command_n);
    if !positive(chatter_n) {
        return Err((
            "tuning.guard_chatter_n",
            format!("must be finite and > 0, got {chatter_n}"),
        ));
    }
    Ok(GuardLimits {
        error_m,
        chatter_n,
        window: t.guard_window_cycles,
    })
}
/// The status's name of a law of the config.
fn law_kind(spec: &LawSpec) -> LawKind {
    match spec {
        LawSpec::Ismc(_) => LawKind::Ismc,
        LawSpec::Cgsta(_) => LawKind::Cgsta,
        LawSpec::Lvgsta(_) => LawKind::Lvgsta,
        LawSpec::Fcgsta(_) => LawKind::Fcgsta,
        LawSpec::Pfvsta(_) => LawKind::Pfvsta,
        LawSpec::Ifvsta(_) => LawKind::Ifvsta,
        LawSpec::Vgpid(_) => LawKind::Vgpid,
    }
}

/// One line from a TOML error: file, line, the line's text and the reason.
fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> String {
    servo_rt::config_error::located_error(file, text, e.span().map(|s| s.start), e.message())
}

/// The law table is an internally tagged enum, and serde loses the key of an error inside
/// it; parse the table again as the one law it names to say which key is wrong.
fn law_error(file: &str, text: &str) -> Option<String> {
    use control::any_law::{CgstaSpec, FcgstaSpec, IsmcSpec, LvgstaSpec, PfvstaSpec};
    let table: toml::Table = toml::from_str(text).ok()?;
    let mut law = table.get("law")?.as_table()?.clone();
    let tag = law.remove("law")?.as_str()?.to_string();
    let sub = toml::to_string(&law).ok()?;
    let err = match tag.as_str() {
        "ismc" => toml::from_str::<IsmcSpec>(&sub).err(),
        "cgsta" => toml::from_str::<CgstaSpec>(&sub).err(),
        "lvgsta" => toml::from_str::<LvgstaSpec>(&sub).err(),
        "fcgsta" => toml::from_str::<FcgstaSpec>(&sub).err(),
        "pfvsta" | "ifvsta" => toml::from_str::<PfvstaSpec>(&sub).err(),
        "vgpid" => toml::from_str::<control::sta::VgpidParams>(&sub).err(),
        _ => None,
    }?;
    let key = err
        .span()
        .and_then(|s| {
            sub.lines()
                .nth(sub[..s.start.min(sub.len())].matches('\n').count())
                .map(str::to_string)
        })
        .map(|l| l.split('=').next().unwrap_or("").trim().to_string())
        .filter(|k| !k.is_empty());
    Some(match key {
        Some(k) => format!(
            "{file}: law.{k}: {}",
            err.message().replace('\n', " ").trim()
        ),
        None => format!("{file}: law: {}", err.message().replace('\n', " ").trim()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/config/wafer-ismc.servo.toml"
        ))
        .expect("the shipped config")
    }

    fn parse_text(text: &str) -> Result<Config, ConfigError> {
        parse(
            text,
            "test.toml",
            Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/config")),
        )
    }

    #[test]
    fn the_shipped_wafer_config_parses_to_ismc_smc_at_5_khz() {
        let cfg = parse_text(&shipped()).expect("parses");
        assert_eq!((cfg.law_kind, cfg.law_mode), (LawKind::Ismc, LawMode::Smc));
        assert!((1.0 / cfg.period_s - 5000.0).abs() < 1e-9);
        assert!(cfg.model.is_some());
    }

    #[test]
    fn an_inverted_envelope_is_refused_before_the_gains_are_checked_against_it() {
        let text = shipped()
            .replace("kappa_min = 0.0", "kappa_min = 2.0")
            .replace("kappa_max = 500.0", "kappa_max = 1.0");
        let e = parse_text(&text).unwrap_err().to_string();
        assert!(e.starts_with("test.toml: gain_envelope: "), "{e}");
    }

    fn linear() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/config/linear-pfvsta.servo.toml"
        ))
        .expect("the shipped config")
    }

    #[test]
    fn a_laws_ranges_must_name_its_live_parameters_and_hold_the_configured_values() {
        let cfg = parse_text(&linear()).unwrap();
        assert_eq!(cfg.file.gain_envelope.ranges.len(), 6);
        for (from, to, why) in [
            (
                "h1_base = [0.0, 4000.0]",
                "h1_base = [50.0, 500.0]",
                "gain_envelope.ranges.h1_base: the configured h1_base 40 is outside it",
            ),
            (
                "h1_base = [0.0, 4000.0]",
                "xi = [0.1, 0.9]",
                "gain_envelope.ranges.xi: xi sets the fractional operator's weights",
            ),
            (
                "h1_base = [0.0, 4000.0]",
                "kappa = [0.0, 500.0]",
                "gain_envelope.ranges.kappa: not a parameter of this law",
            ),
            (
                "h1_base = [0.0, 4000.0]",
                "h1_base = [500.0, 0.0]",
                "gain_envelope.ranges.h1_base: needs [min, max]",
            ),
        ] {
            let e = parse_text(&linear().replace(from, to))
                .unwrap_err()
                .to_string();
            assert!(e.starts_with(&format!("test.toml: {why}")), "{e}");
        }
        let ismc = shipped() + "\n[gain_envelope.ranges]\nkappa = [0.0, 100.0]\n";
        let e = parse_text(&ismc).unwrap_err().to_string();
        assert!(e.contains("ISMC's envelope is kappa_min"), "{e}");
    }

    #[test]
    fn a_live_parameter_is_checked_against_its_range_and_one_without_keeps_its_value() {
        let text = linear()
            .replace("h2_base = [0.0, 2000.0]\n", "")
            .replace("h1_base = [0.0, 4000.0]", "h1_base = [0.0, 500.0]");
        let cfg = parse_text(&text).unwrap();
        let env = &cfg.file.gain_envelope;
        let set = |name, v| cfg.law.params().with(name, v).unwrap();
        let ok = env.check_params(&cfg.law, set("h1_base", 60.0), StabilityBound::Enforce);
        assert_eq!(ok.unwrap().params().get("h1_base"), Some(60.0));
        let e = env
            .check_params(&cfg.law, set("h1_base", 900.0), StabilityBound::Enforce)
            .unwrap_err();
        assert_eq!(
            (e.key, e.why.as_str()),
            (
                "h1_base",
                "h1_base 900 is outside the gain envelope [0, 500]"
            )
        );
        let e = env
            .check_params(&cfg.law, set("h2_base", 30.0), StabilityBound::Enforce)
            .unwrap_err();
        assert!(
            e.why
                .contains("no range in gain_envelope.ranges: it stays at its configured 20"),
            "{}",
            e.why
        );
        let e = env
            .check_params(&cfg.law, set("xi", 0.6), StabilityBound::Enforce)
            .unwrap_err();
        assert_eq!(e.key, "xi");
        assert!(e.reply().len() <= 120, "{}", e.reply());
    }

    #[test]
    fn configured_gains_outside_the_envelope_name_the_gain() {
        let text = shipped().replacen("kappa = ", "kappa = 1e6 #", 1);
        let e = parse_text(&text).unwrap_err().to_string();
        assert!(
            e.starts_with("test.toml: law.kappa: kappa 1e6 is outside the gain envelope"),
            "{e}"
        );
    }

    #[test]
    fn the_envelope_check_builds_gains_only_inside_it() {
        let env = GainEnvelope::default();
        assert_eq!(
            env.check(40.0, 0.02, StabilityBound::Enforce)
                .map(|g| (g.kappa(), g.eps())),
            Ok((40.0, 0.02))
        );
        assert_eq!(
            env.check(f64::NAN, 0.02, StabilityBound::Enforce)
                .unwrap_err()
                .key,
            "kappa"
        );
        assert_eq!(
            env.check(40.0, 0.0, StabilityBound::Enforce)
                .unwrap_err()
                .key,
            "eps"
        );
        assert_eq!(
            env.check(2e4, 0.02, StabilityBound::Enforce)
                .unwrap_err()
                .key,
            "kappa"
        );
    }

    #[test]
    fn gains_far_past_the_stability_limit_are_refused_unless_overridden() {
        let cfg = parse_text(&shipped()).unwrap();
        let env = cfg.file.gain_envelope;
        let limit = env.kappa_over_eps_limit.expect("the model's limit");
        assert!((limit - 23_146.12).abs() < 1.0, "BDF2 limit {limit}");
        let e = env.check(500.0, 1e-4, StabilityBound::Enforce).unwrap_err();
        assert_eq!(
            e.reply(),
            "refused: kappa/eps 5.00e6 is past the stability bound 185169 (8x the limit); --past-stability-limit overrides"
        );
        // The reply's 120-byte text holds it whole, also with a longer bound and margin.
        let wide = GainEnvelope {
            eps_min: 1e-12,
            kappa_over_eps_margin: 7.5,
            kappa_over_eps_limit: Some(1e9),
            ..env.clone()
        };
        let e = wide
            .check(500.0, 1e-8, StabilityBound::Enforce)
            .unwrap_err();
        assert!(e.reply().len() <= 120, "{}: {}", e.reply().len(), e.reply());
        let text = shipped().replace("kappa = 40.0", "kappa = 500.0");
        let text = text.replace("eps = 0.02", "eps = 0.0001");
        let at_load = parse_text(&text).unwrap_err().to_string();
        assert!(
            at_load.contains("raise gain_envelope.kappa_over_eps_margin"),
            "{at_load}"
        );
        let g = env.check(500.0, 1e-4, StabilityBound::Override).unwrap();
        assert!(env.past_bound(&g));
        let fine = env.check(100.0, 0.005, StabilityBound::Enforce).unwrap();
        assert!(!env.past_bound(&fine));
    }

    #[test]
    fn a_refusal_of_a_huge_gain_is_short_enough_to_reach_the_operator_whole() {
        let e = GainEnvelope::default()
            .check(1e300, 0.02, StabilityBound::Enforce)
            .unwrap_err();
        assert_eq!(e.why, "kappa 1e300 is outside the gain envelope [0, 10000]");
    }

    #[test]
    fn a_gain_that_is_not_a_number_is_refused_as_such_not_as_outside_the_envelope() {
        let e = GainEnvelope::default()
            .check(f64::NAN, 0.02, StabilityBound::Enforce)
            .unwrap_err();
        assert!(e.why.contains("finite"), "{}", e.why);
    }

    #[test]
    fn a_watchdog_that_trips_on_the_first_late_sample_is_refused() {
        let text = shipped().replace("max_bad_cycles = 50", "max_bad_cycles = 0");
        let e = parse_text(&text).unwrap_err().to_string();
        assert!(
            e.contains("watchdog.max_bad_cycles: must be at least 1"),
            "{e}"
        );
    }

    #[test]
    fn the_plant_clock_is_the_default_and_its_early_wake_must_fit_the_period() {
        let cfg = parse_text(&shipped()).unwrap();
        assert_eq!(cfg.file.realtime.clock, ClockSetting::Plant);
        assert_eq!(cfg.wake_early_ns(), 50_000);
        // At 20 kHz the default is a quarter period.
        let fast = shipped().replace("rate_hz = 5000.0", "rate_hz = 20000.0");
        let fast = fast.replace("law = \"ismc\"\nmode = \"smc\"\nkappa = 40.0     # N\neps = 0.02       # m/s\nff_delay = 3", "law = \"pfvsta\"\nk1 = 33.0\nk2 = 10000.0\nxi = 0.5\na = 0.5\nh1 = { per_accel = 0.01, base = 40.0 }\nh2 = { per_accel = 0.01, base = 20.0 }");
        assert_eq!(parse_text(&fast).unwrap().wake_early_ns(), 12_500);
        let text = shipped().replace("[realtime]\n", "[realtime]\nwake_early_us = 200\n");
        let e = parse_text(&text).unwrap_err().to_string();
        assert!(
            e.contains("realtime.wake_early_us: must be shorter than the period"),
            "{e}"
        );
    }

    #[test]
    fn a_host_check_is_left_to_load() {
        let text = shipped().replace("cpu = 1", "cpu = 4096");
        assert!(parse_text(&text).is_ok());
        let p = std::env::temp_dir().join(format!("servo-cfg-{}.toml", std::process::id()));
        std::fs::write(&p, text).unwrap();
        let e = load(&p).unwrap_err().to_string();
        std::fs::remove_file(&p).ok();
        assert!(
            e.contains(": realtime.cpu: this machine has cores 0-"),
            "{e}"
        );
    }
}
