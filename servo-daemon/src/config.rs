//! The daemon's configuration: TOML parsed into typed structs and checked once, here. An
//! invalid value is refused with the file, the key and the reason in one line; nothing
//! downstream checks again.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use control::any_law::{AnyLaw, LawSpec};
use control::models::StageModelFile;
use control::profile::MoveLimits;
use serde::Deserialize;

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
    /// What the loop outputs when not Enabled.
    #[serde(default)]
    pub safe: SafeSection,
    /// Where the setpoint comes from.
    #[serde(default)]
    pub setpoint: SetpointSection,
    /// Named move profiles (`default` is used when a move names none).
    pub profiles: BTreeMap<String, ProfileSection>,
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
    /// Lockstep: busy-poll for the next sample this long before sleeping between polls, µs.
    #[serde(default = "default_spin")]
    pub lockstep_spin_us: u64,
    /// Lockstep: sleep between polls after the spin, µs.
    #[serde(default = "default_sleep")]
    pub lockstep_sleep_us: u64,
}

impl Default for RealtimeSection {
    fn default() -> Self {
        Self {
            cpu: None,
            priority: None,
            lock_memory: true,
            lockstep_spin_us: default_spin(),
            lockstep_sleep_us: default_sleep(),
        }
    }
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

/// The envelope live gain updates must stay in (ISMC: κ and ε).
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainEnvelope {
    /// Smallest κ, N.
    pub kappa_min: f64,
    /// Largest κ, N.
    pub kappa_max: f64,
    /// Smallest ε, m/s.
    pub eps_min: f64,
    /// Largest ε, m/s.
    pub eps_max: f64,
}

impl Default for GainEnvelope {
    fn default() -> Self {
        Self {
            kappa_min: 0.0,
            kappa_max: 1e4,
            eps_min: 1e-9,
            eps_max: 1e3,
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
    /// Its name for the status.
    pub law_name: String,
    /// Loop period, s (the model's sample time).
    pub period_s: f64,
    /// The named profiles as move limits.
    pub profiles: BTreeMap<String, MoveLimits>,
}

/// A config that cannot be used: one line.
#[derive(Debug)]
pub struct ConfigError(pub String);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

/// Reads and checks a config file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError(format!("{shown}: cannot read: {e}")))?;
    let file: FileConfig = toml::from_str(&text).map_err(|e| {
        ConfigError(law_error(&shown, &text).unwrap_or_else(|| toml_error(&shown, &text, &e)))
    })?;
    let bad = |key: &str, why: String| ConfigError(format!("{shown}: {key}: {why}"));
    ipc_types::validate_axis(&file.axis).map_err(|e| bad("axis", e))?;
    if !(file.rate_hz.is_finite() && (100.0..=20_000.0).contains(&file.rate_hz)) {
        return Err(bad(
            "rate_hz",
            format!("must be between 100 and 20000 Hz, got {}", file.rate_hz),
        ));
    }
    let model = match &file.model.file {
        Some(p) => {
            let p = path.parent().unwrap_or(Path::new(".")).join(p);
            let text = std::fs::read_to_string(&p)
                .map_err(|e| bad("model.file", format!("cannot read {}: {e}", p.display())))?;
            StageModelFile::from_json(&text).map_err(|e| bad("model.file", e.to_string()))?
        }
        None => control::models::seed000(),
    };
    let (law, law_name, period_s) = match &file.law {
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
            let env = &file.gain_envelope;
            if !(spec.kappa >= env.kappa_min && spec.kappa <= env.kappa_max) {
                return Err(bad(
                    "law.kappa",
                    format!(
                        "{} is outside the gain envelope [{}, {}]",
                        spec.kappa, env.kappa_min, env.kappa_max
                    ),
                ));
            }
            if !(spec.eps >= env.eps_min && spec.eps <= env.eps_max) {
                return Err(bad(
                    "law.eps",
                    format!(
                        "{} is outside the gain envelope [{}, {}]",
                        spec.eps, env.eps_min, env.eps_max
                    ),
                ));
            }
            let law = file
                .law
                .build(model.period_s(), Some(&model))
                .map_err(|e| bad("law", e.to_string()))?;
            let mode = match spec.mode {
                control::ismc::IsmcMode::Pd => "pd",
                control::ismc::IsmcMode::Pid => "pid",
                control::ismc::IsmcMode::Smc => "smc",
            };
            (law, format!("ismc-{mode}"), model.period_s())
        }
        other => {
            let period_s = 1.0 / file.rate_hz;
            let law = other
                .build(period_s, None)
                .map_err(|e| bad("law", e.to_string()))?;
            (law, other.name().to_lowercase(), period_s)
        }
    };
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
    let rt = &file.realtime;
    if let Some(p) = rt.priority {
        if !(1..=99).contains(&p) {
            return Err(bad(
                "realtime.priority",
                format!("SCHED_FIFO priority must be 1-99, got {p}"),
            ));
        }
    }
    if let Some(cpu) = rt.cpu {
        let n = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        if cpu >= n {
            return Err(bad(
                "realtime.cpu",
                format!("this machine has cores 0-{}, got {cpu}", n - 1),
            ));
        }
    }
    if rt.lockstep_sleep_us == 0 || rt.lockstep_sleep_us > 10_000 {
        return Err(bad(
            "realtime.lockstep_sleep_us",
            format!("must be 1..=10000, got {}", rt.lockstep_sleep_us),
        ));
    }
    let w = &file.watchdog;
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
    Ok(Config {
        file,
        law,
        law_name,
        period_s,
        profiles,
    })
}
/// One line from a TOML error: file, line, the line's text and the reason.
fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> String {
    ipc_types::located_error(file, text, e.span().map(|s| s.start), e.message())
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
