//! The emulator's configuration file: TOML, checked once here; an invalid value is refused
//! with the file, the key and the reason.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::adapter::{RealtimeSection, WatchdogSection};
pub use servo_rt::config_error::ConfigError;

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// Axis the emulator serves.
    pub axis: String,
    /// The plant model.
    pub plant: PlantSection,
    /// Disturbances, noise and delay.
    #[serde(default)]
    pub stage: StageSection,
    /// When commands stop.
    #[serde(default)]
    pub watchdog: WatchdogSection,
    /// How the emulator waits for a command.
    #[serde(default)]
    pub poll: PollSection,
    /// Scheduling of the emulator's thread.
    #[serde(default)]
    pub realtime: RealtimeSection,
    /// Faults to inject (tests).
    #[serde(default)]
    pub fault: Vec<FaultSection>,
}

/// Which plant.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantSection {
    /// `seed000` (the wafer stage of Heertjes & Vardar) or `seed002` (the linear-motor stage
    /// of Kuang et al.).
    pub model: String,
    /// A model file to read instead of the shipped one (relative to the config file).
    pub model_file: Option<PathBuf>,
    /// Sample rate, Hz: the seed-002 plant is discretised at it (10 kHz by default); the
    /// seed-000 plant is sampled at its file's rate, which this must match if given.
    pub rate_hz: Option<f64>,
    /// Seed 000 only: a stage the model file does not describe. Each key given replaces that
    /// parameter of the file's plant structure (`plant.params`), and the plant is rebuilt from
    /// them by the file's own discretisation (`control::ident::StageParams`); a delay of whole
    /// samples is `stage.extra_delay`.
    pub perturb: Option<PerturbSection>,
}

/// The seed-000 plant's physical parameters to replace (absolute values).
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerturbSection {
    /// Rigid-body mass, kg.
    pub mass_kg: Option<f64>,
    /// First resonance, Hz.
    pub f1_hz: Option<f64>,
    /// Its damping ratio.
    pub z1: Option<f64>,
    /// Second resonance, Hz.
    pub f2_hz: Option<f64>,
    /// Its damping ratio.
    pub z2: Option<f64>,
    /// Anti-resonance, Hz.
    pub fa_hz: Option<f64>,
    /// Its damping ratio.
    pub za: Option<f64>,
    /// All-pass corners (the delay of the actuator and sensor chain), Hz.
    pub fd1_hz: Option<f64>,
    /// The second corner, Hz.
    pub fd2_hz: Option<f64>,
}

impl PerturbSection {
    /// `base` with every key given replaced.
    pub fn apply(&self, base: control::ident::StageParams) -> control::ident::StageParams {
        let mut p = base;
        for (field, v) in [
            (&mut p.mass_kg, self.mass_kg),
            (&mut p.f1_hz, self.f1_hz),
            (&mut p.z1, self.z1),
            (&mut p.f2_hz, self.f2_hz),
            (&mut p.z2, self.z2),
            (&mut p.fa_hz, self.fa_hz),
            (&mut p.za, self.za),
            (&mut p.fd1_hz, self.fd1_hz),
            (&mut p.fd2_hz, self.fd2_hz),
        ] {
            if let Some(v) = v {
                *field = v;
            }
        }
        p
    }
}

/// A step signal.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepSection {
    /// Switch-on time, s.
    #[serde(default)]
    pub at_s: f64,
    /// Value after the switch.
    pub value: f64,
}

/// Disturbances, noise and delay, as in `control::stage::StageConfig`.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageSection {
    /// Input force disturbance f_d, N.
    pub force_disturbance_n: Option<StepSection>,
    /// Output (measurement) disturbance d, m.
    pub output_disturbance_m: Option<StepSection>,
    /// Standard deviation of the measurement noise, m.
    #[serde(default)]
    pub noise_std_m: f64,
    /// Seed of the noise.
    #[serde(default)]
    pub noise_seed: u64,
    /// Extra actuator delay, samples.
    #[serde(default)]
    pub extra_delay: usize,
    /// A brake holds the stage still whenever no Enabled loop drives it (safe commands, no
    /// commands): a disabled axis does not drift under `force_disturbance_n`.
    #[serde(default)]
    pub brake_when_safe: bool,
}

/// Lockstep (`--clock lockstep`): how to wait for the command of each sample. On its own
/// clock the plant waits for nothing.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PollSection {
    /// Busy-poll this long after publishing a sample, µs (a lockstep daemon answers within
    /// a few µs).
    pub spin_us: u64,
    /// Then sleep this long between polls, µs.
    pub sleep_us: u64,
}

impl Default for PollSection {
    fn default() -> Self {
        Self {
            spin_us: 50,
            sleep_us: 10,
        }
    }
}

/// One injected fault.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultSection {
    /// `drop`, `delay`, `nan`, `sequence` or `freeze`.
    pub kind: FaultKind,
    /// First sample it affects.
    pub from_cycle: u64,
    /// How many samples it affects (for `freeze`: how many periods the emulator hangs).
    #[serde(default = "one")]
    pub cycles: u64,
    /// For `delay`: how late each sample is published, µs.
    #[serde(default)]
    pub delay_us: u64,
}

fn one() -> u64 {
    1
}

/// What a fault does to a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FaultKind {
    /// The sample is not published.
    Drop,
    /// The sample is published `delay_us` late.
    Delay,
    /// The position is NaN.
    Nan,
    /// The sample carries a wrong cycle number.
    Sequence,
    /// The emulator hangs (publishes and reads nothing) for `cycles` periods.
    Freeze,
}

/// The checked configuration.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file as written, all values checked.
    pub file: FileConfig,
    /// The model file's text (shipped or read from disk).
    pub model_json: Option<String>,
    /// A perturbed seed-000 plant (`[plant.perturb]`), checked.
    pub perturbed: Option<control::ident::StageParams>,
}

/// Reads and checks a config file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let shown = path.display();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError(format!("{shown}: cannot read: {e}")))?;
    let file: FileConfig = toml::from_str(&text)
        .map_err(|e| ConfigError(toml_error(&shown.to_string(), &text, &e)))?;
    let bad = |key: &str, why: String| ConfigError(format!("{shown}: {key}: {why}"));
    ipc_types::validate_axis(&file.axis).map_err(|e| bad("axis", e))?;
    let model_json = match file.plant.model.as_str() {
        "seed000" | "seed002" => match &file.plant.model_file {
            Some(p) => {
                let p = path.parent().unwrap_or(Path::new(".")).join(p);
                Some(std::fs::read_to_string(&p).map_err(|e| {
                    bad(
                        "plant.model_file",
                        format!("cannot read {}: {e}", p.display()),
                    )
                })?)
            }
            None => None,
        },
        other => {
            return Err(bad(
                "plant.model",
                format!("unknown model {other:?}; expected \"seed000\" or \"seed002\""),
            ));
        }
    };
    let perturbed = match (&file.plant.perturb, file.plant.model.as_str()) {
        (None, _) => None,
        (Some(_), "seed002") => {
            return Err(bad(
                "plant.perturb",
                "only the seed-000 plant has these parameters".into(),
            ));
        }
        (Some(pert), _) => {
            let text = model_json
                .as_deref()
                .unwrap_or(control::models::SEED000_JSON);
            let base = control::ident::StageParams::from_model_json(text)
                .map_err(|e| bad("plant.model_file", e.to_string()))?;
            if base.delay_samples != 0 {
                return Err(bad(
                    "plant.perturb",
                    "the model file's plant has a whole-sample delay; give it as stage.extra_delay"
                        .into(),
                ));
            }
            let p = pert.apply(base);
            let period = control::models::StageModelFile::from_json(text)
                .map_err(|e| bad("plant.model_file", e.to_string()))?
                .period_s();
            p.check(period)
                .map_err(|e| bad("plant.perturb", e.to_string()))?;
            Some(p)
        }
    };
    if let Some(r) = file.plant.rate_hz {
        if !(r.is_finite() && (100.0..=20_000.0).contains(&r)) {
            return Err(bad(
                "plant.rate_hz",
                format!("must be between 100 and 20000 Hz, got {r}"),
            ));
        }
    }
    let s = &file.stage;
    if !(s.noise_std_m.is_finite() && s.noise_std_m >= 0.0) {
        return Err(bad(
            "stage.noise_std_m",
            format!("must be finite and >= 0, got {}", s.noise_std_m),
        ));
    }
    if s.extra_delay > control::stage::MAX_EXTRA_DELAY {
        return Err(bad(
            "stage.extra_delay",
            format!(
                "at most {} samples, got {}",
                control::stage::MAX_EXTRA_DELAY,
                s.extra_delay
            ),
        ));
    }
    for (key, st) in [
        ("stage.force_disturbance_n", s.force_disturbance_n),
        ("stage.output_disturbance_m", s.output_disturbance_m),
    ] {
        if let Some(st) = st {
            if !(st.at_s.is_finite() && st.value.is_finite()) {
                return Err(bad(key, "at_s and value must be finite".into()));
            }
        }
    }
    if file.watchdog.command_timeout_cycles == 0 {
        return Err(bad(
            "watchdog.command_timeout_cycles",
            "must be at least 1".into(),
        ));
    }
    if let Some(p) = file.realtime.priority {
        if !(1..=99).contains(&p) {
            return Err(bad(
                "realtime.priority",
                format!("SCHED_FIFO priority must be 1-99, got {p}"),
            ));
        }
    }
    if file.poll.sleep_us == 0 || file.poll.sleep_us > 10_000 {
        return Err(bad(
            "poll.sleep_us",
            format!("must be 1..=10000, got {}", file.poll.sleep_us),
        ));
    }
    for (i, f) in file.fault.iter().enumerate() {
        if f.cycles == 0 {
            return Err(bad(
                &format!("fault[{i}].cycles"),
                "must be at least 1".into(),
            ));
        }
        if f.kind == FaultKind::Delay && f.delay_us == 0 {
            return Err(bad(
                &format!("fault[{i}].delay_us"),
                "a delay fault needs delay_us > 0".into(),
            ));
        }
    }
    Ok(Config {
        file,
        model_json,
        perturbed,
    })
}
/// One line from a TOML error: file, line, the line's text and the reason.
fn toml_error(file: &str, text: &str, e: &toml::de::Error) -> String {
    servo_rt::config_error::located_error(file, text, e.span().map(|s| s.start), e.message())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load_text(name: &str, text: &str) -> Result<Config, ConfigError> {
        let dir = std::env::temp_dir().join(format!("plant-cfg-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("plant.toml");
        std::fs::write(&path, text).expect("write");
        load(&path)
    }

    #[test]
    fn perturbed_stage_replaces_only_the_keys_given() {
        let c = load_text(
            "ok",
            "axis = \"p-x\"\n[plant]\nmodel = \"seed000\"\n[plant.perturb]\nmass_kg = 157.4625\nf1_hz = 166.5\n",
        )
        .expect("valid");
        let p = c.perturbed.expect("perturbed");
        let base = control::ident::StageParams::seed000();
        assert_eq!(p.mass_kg, 157.4625);
        assert_eq!(p.f1_hz, 166.5);
        assert_eq!(p.f2_hz, base.f2_hz);
        assert_eq!(p.z1, base.z1);
    }

    #[test]
    fn perturbed_stage_out_of_range_is_refused_with_the_key() {
        for (name, body) in [
            ("zeta", "z1 = 1.5"),
            ("mass", "mass_kg = -3.0"),
            ("nyquist", "f2_hz = 2600.0"),
            ("unknown", "mass = 150.0"),
        ] {
            let e = load_text(
                name,
                &format!("axis = \"p-x\"\n[plant]\nmodel = \"seed000\"\n[plant.perturb]\n{body}\n"),
            )
            .expect_err(name);
            assert!(
                e.0.contains("perturb") || e.0.contains("mass"),
                "{name}: {}",
                e.0
            );
        }
        let e = load_text(
            "seed002",
            "axis = \"p-x\"\n[plant]\nmodel = \"seed002\"\n[plant.perturb]\nmass_kg = 2.0\n",
        )
        .expect_err("seed002");
        assert!(e.0.contains("plant.perturb"), "{}", e.0);
    }

    #[test]
    fn shipped_perturbed_config_is_the_seed000_stage_mass_up_15_and_f1_down_10_percent() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/config/wafer-perturbed.plant.toml");
        let p = load(&path).expect("valid").perturbed.expect("perturbed");
        let base = control::ident::StageParams::seed000();
        assert!((p.mass_kg / base.mass_kg - 1.15).abs() < 1e-12);
        assert!((p.f1_hz / base.f1_hz - 0.9).abs() < 1e-12);
        assert_eq!(p.f2_hz, base.f2_hz);
    }
}
