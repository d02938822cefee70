//! The adapter's configuration file: TOML, checked once here; an invalid value is refused
//! with the file, the key and the reason.

use std::path::Path;

use serde::Deserialize;

use plant_emulator::adapter::{RealtimeSection, WatchdogSection};
pub use servo_rt::config_error::ConfigError;

use crate::cia402::SafeAction;
use crate::pdo::{self, Object};

/// The file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileConfig {
    /// Axis the adapter serves.
    pub axis: String,
    /// The network interface of the EtherCAT segment.
    pub interface: String,
    /// Bus cycle rate, Hz: the daemon's `rate_hz`.
    pub rate_hz: f64,
    /// The drive.
    pub drive: DriveSection,
    /// The PDO assignment written in PreOp.
    #[serde(default)]
    pub pdo: PdoSection,
    /// Bus timing and fault detection.
    #[serde(default)]
    pub bus: BusSection,
    /// When commands stop.
    #[serde(default)]
    pub watchdog: WatchdogSection,
    /// Scheduling of the cyclic thread.
    #[serde(default)]
    pub realtime: RealtimeSection,
}

/// The drive and its scaling.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveSection {
    /// SubDevice position on the bus (0: the first).
    #[serde(default)]
    pub position: u16,
    /// Encoder counts per metre of position actual 0x6064.
    pub counts_per_m: f64,
    /// Motor force per N·m of torque, N/(N·m) (0x6071 and 0x6077 are per mille of the rated
    /// torque 0x6076, read from the drive).
    pub force_per_nm: f64,
    /// The largest force sent to the drive, N.
    pub max_force_n: f64,
    /// While the loop is not Enabled: `quick-stop` or `disable`.
    pub safe: SafeName,
}

/// [`SafeAction`] as written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SafeName {
    /// Quick stop.
    QuickStop,
    /// Disable operation.
    Disable,
}

impl SafeName {
    /// The action.
    pub fn action(self) -> SafeAction {
        match self {
            SafeName::QuickStop => SafeAction::QuickStop,
            SafeName::Disable => SafeAction::Disable,
        }
    }
}

/// The objects mapped into RxPDO 0x1600 and TxPDO 0x1A00, by name (see [`pdo::Object`]).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdoSection {
    /// RxPDO (outputs): must hold `controlword` and `target-torque`.
    pub rx: Vec<String>,
    /// TxPDO (inputs): must hold `statusword` and `position-actual`.
    pub tx: Vec<String>,
}

impl Default for PdoSection {
    fn default() -> Self {
        let names = |l: &[Object]| l.iter().map(|o| o.name().to_string()).collect();
        Self {
            rx: names(pdo::DEFAULT_RX),
            tx: names(pdo::DEFAULT_TX),
        }
    }
}

/// Bus timing.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusSection {
    /// A cyclic frame not back within this share of the period is lost.
    pub reply_timeout_fraction: f64,
    /// What the drive synchronises on.
    pub distributed_clocks: DcMode,
    /// The bus's timing histograms go to the log this often while it runs, s.
    pub report_every_s: f64,
    /// Frames per cycle: 1 (the loop's command goes with the next cycle's frame) or 2 (it
    /// goes the moment it is written, in a second frame; needs SYNC0).
    pub frames_per_cycle: u8,
}

impl Default for BusSection {
    fn default() -> Self {
        Self {
            reply_timeout_fraction: 0.5,
            distributed_clocks: DcMode::Off,
            report_every_s: 10.0,
            frames_per_cycle: 1,
        }
    }
}

/// `bus.distributed_clocks` as written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DcMode {
    /// No DC: the drive runs on the frames (free run).
    Off,
    /// DC SYNC0 at the loop period where the drive has a distributed clock: it latches its
    /// inputs and applies its outputs on the pulse, and our cycle starts on its edges.
    Sync0,
}

/// The checked configuration.
#[derive(Debug, Clone)]
pub struct Config {
    /// The file as written, all values checked.
    pub file: FileConfig,
    /// The RxPDO objects, in order.
    pub rx: Vec<Object>,
    /// The TxPDO objects, in order.
    pub tx: Vec<Object>,
}

impl Config {
    /// The bus period, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.file.rate_hz).round() as u64
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// Reads and checks a config file.
pub fn load(path: &Path) -> Result<Config, ConfigError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError(format!("{shown}: cannot read: {e}")))?;
    let file: FileConfig = toml::from_str(&text).map_err(|e| {
        ConfigError(servo_rt::config_error::located_error(
            &shown,
            &text,
            e.span().map(|s| s.start),
            e.message(),
        ))
    })?;
    let bad = |key: &str, why: String| ConfigError(format!("{shown}: {key}: {why}"));
    ipc_types::validate_axis(&file.axis).map_err(|e| bad("axis", e))?;
    if file.interface.is_empty() {
        return Err(bad("interface", "must name a network interface".into()));
    }
    if !(file.rate_hz.is_finite() && (100.0..=20_000.0).contains(&file.rate_hz)) {
        return Err(bad(
            "rate_hz",
            format!("must be between 100 and 20000 Hz, got {}", file.rate_hz),
        ));
    }
    let d = &file.drive;
    for (key, v) in [
        ("drive.counts_per_m", d.counts_per_m),
        ("drive.force_per_nm", d.force_per_nm),
        ("drive.max_force_n", d.max_force_n),
    ] {
        if !positive(v) {
            return Err(bad(key, format!("must be finite and > 0, got {v}")));
        }
    }
    let f = file.bus.reply_timeout_fraction;
    if !(f.is_finite() && f > 0.0 && f < 1.0) {
        return Err(bad(
            "bus.reply_timeout_fraction",
            format!("must be in (0, 1): the reply must come within the period, got {f}"),
        ));
    }
    let r = file.bus.report_every_s;
    if !(positive(r) && r <= 86_400.0) {
        return Err(bad(
            "bus.report_every_s",
            format!("must be in (0, 86400] s, got {r}"),
        ));
    }
    let period_ns = 1e9 / file.rate_hz;
    if file.bus.distributed_clocks == DcMode::Sync0 && period_ns.fract() != 0.0 {
        return Err(bad(
            "bus.distributed_clocks",
            format!(
                "SYNC0 needs a period of whole ns (it would drift from the loop's), rate_hz {} gives {period_ns:.3} ns",
                file.rate_hz
            ),
        ));
    }
    match (file.bus.frames_per_cycle, file.bus.distributed_clocks) {
        (1, _) | (2, DcMode::Sync0) => {}
        (2, DcMode::Off) => {
            return Err(bad(
                "bus.frames_per_cycle",
                "2 needs bus.distributed_clocks = \"sync0\": without DC the drive runs a cycle on every frame of process data, so a second frame would be a second drive cycle".into(),
            ));
        }
        (n, _) => {
            return Err(bad(
                "bus.frames_per_cycle",
                format!("must be 1 or 2, got {n}"),
            ));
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
    let rx = pdo::parse_list(&file.pdo.rx, pdo::Direction::Rx).map_err(|e| bad("pdo.rx", e))?;
    let tx = pdo::parse_list(&file.pdo.tx, pdo::Direction::Tx).map_err(|e| bad("pdo.tx", e))?;
    Ok(Config { file, rx, tx })
}
