//! The committed gains and their history, kept in a state file so that a restart (systemd
//! restarts the daemon on a watchdog or a crash) comes back on them: JSON, written whole
//! and atomically (a temporary file, fsync, rename, fsync of the directory), so a crash or a
//! full disk leaves the old file or the new one, never half of one.

use std::io::Write;
use std::path::{Path, PathBuf};

use std::collections::BTreeMap;

use control::any_law::AnyLaw;
use control::ismc::GainsError;
use control::law_params::{CheckedParams, LawParams};
use serde::{Deserialize, Serialize};

use crate::config::{GainEnvelope, StabilityBound};

/// The format of the state file: 2, named parameters of any law. Format 1 (ISMC's κ, ε)
/// is read as the parameters `kappa`, `eps`; another one is refused, not guessed at.
const FORMAT: u32 = 2;

/// One commit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsEntry {
    /// The version the gains ran under.
    pub version: u64,
    /// Every parameter of the law, by name.
    pub params: BTreeMap<String, f64>,
    /// J a tuning session measured them at, m².
    pub cost_m2: Option<f64>,
    /// When, ns since the Unix epoch.
    pub unix_time_ns: u64,
    /// Who committed them.
    pub tool: String,
    /// Committed past the κ/ε stability bound (with the override).
    pub past_limit: bool,
}

impl GainsEntry {
    /// The parameters of `params` as an entry.
    pub fn named(params: &LawParams) -> BTreeMap<String, f64> {
        params
            .iter()
            .map(|(p, v)| (p.name.to_string(), v))
            .collect()
    }

    /// The entry's parameters onto the law's (a name the law lacks is an error).
    pub fn params_of(&self, law: &AnyLaw) -> Result<LawParams, GainsError> {
        self.params
            .iter()
            .try_fold(law.params(), |p, (name, &v)| p.with(name, v))
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile<E = GainsEntry> {
    format: u32,
    axis: String,
    /// Oldest first; the last is in force.
    history: Vec<E>,
}

/// A commit of format 1: ISMC's κ, ε.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EntryV1 {
    version: u64,
    kappa: f64,
    eps: f64,
    cost_m2: Option<f64>,
    unix_time_ns: u64,
    tool: String,
    past_limit: bool,
}

impl From<EntryV1> for GainsEntry {
    fn from(e: EntryV1) -> Self {
        GainsEntry {
            version: e.version,
            params: [("kappa".to_string(), e.kappa), ("eps".to_string(), e.eps)].into(),
            cost_m2: e.cost_m2,
            unix_time_ns: e.unix_time_ns,
            tool: e.tool,
            past_limit: e.past_limit,
        }
    }
}

/// The history of one axis, and where it is kept (nowhere: not persisted).
#[derive(Debug)]
pub struct GainsStore {
    path: Option<PathBuf>,
    axis: String,
    history: Vec<GainsEntry>,
}

/// What opening the store found, for the log.
#[derive(Debug, PartialEq)]
pub enum Opened {
    /// No state directory: commits last until the daemon stops.
    NotPersisted,
    /// No state file yet.
    Fresh(PathBuf),
    /// The committed gains of the file.
    Committed(PathBuf),
    /// The file could not be used; it was moved to `aside` (or could not be: `aside` None).
    Rejected {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
        /// Where it is now.
        aside: Option<PathBuf>,
    },
}

impl Opened {
    /// One line for the log: what happened and, where there is something to do, what.
    pub fn line(&self) -> String {
        match self {
            Opened::NotPersisted => "committed gains are not persisted (no --state-dir and no $STATE_DIRECTORY): a restart comes back on the config's".into(),
            Opened::Fresh(p) => format!("no committed gains yet in {}: the config's are in force", p.display()),
            Opened::Committed(p) => format!("committed gains from {}", p.display()),
            Opened::Rejected { path, why, aside } => format!(
                "gains state file {} not used ({why}): the config's gains are in force; the file is kept at {} for a person to read",
                path.display(),
                aside.as_ref().map_or("its place (it could not be moved)".to_string(), |a| a.display().to_string())
            ),
        }
    }
}

impl GainsStore {
    /// The store of `axis` in `dir` (`None`: not persisted). A file that is corrupt, of
    /// another axis, format or law, or whose committed gains `envelope` refuses for the
    /// configured `law`, is moved aside and the store starts empty.
    pub fn open(
        dir: Option<&Path>,
        axis: &str,
        envelope: &GainEnvelope,
        law: &AnyLaw,
    ) -> (Self, Opened) {
        let mut store = Self {
            path: dir.map(|d| d.join(format!("{axis}.gains.json"))),
            axis: axis.to_string(),
            history: Vec::new(),
        };
        let Some(path) = store.path.clone() else {
            return (store, Opened::NotPersisted);
        };
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return (store, Opened::Fresh(path));
            }
            Err(e) => {
                let why = format!("cannot read it: {e}");
                return (
                    store,
                    Opened::Rejected {
                        path,
                        why,
                        aside: None,
                    },
                );
            }
        };
        match parse(&text, axis, envelope, law) {
            Ok(history) => {
                store.history = history;
                (store, Opened::Committed(path))
            }
            Err(why) => {
                let aside = path
                    .with_extension(format!("json.rejected-{}", unix_time_ns() / 1_000_000_000));
                let aside = std::fs::rename(&path, &aside).ok().map(|()| aside);
                (store, Opened::Rejected { path, why, aside })
            }
        }
    }

    /// The gains in force after a restart, and their version (checked at `open` and at
    /// every commit, so `None` only without a commit).
    pub fn committed(&self, envelope: &GainEnvelope, law: &AnyLaw) -> Option<(CheckedParams, u64)> {
        let e = self.history.last()?;
        checked(e, envelope, law).ok().map(|p| (p, e.version))
    }

    /// Every commit, oldest first.
    pub fn history(&self) -> &[GainsEntry] {
        &self.history
    }

    /// The first version no commit has used.
    pub fn next_version(&self) -> u64 {
        self.history
            .iter()
            .map(|e| e.version + 1)
            .max()
            .unwrap_or(1)
    }

    /// Appends `entry` and writes the file; on an error (a full disk, no rights) the file
    /// and the history stay as they were.
    pub fn commit(&mut self, entry: GainsEntry) -> Result<(), String> {
        self.history.push(entry);
        let written = self.write();
        if written.is_err() {
            self.history.pop();
        }
        written
    }

    fn write(&self) -> Result<(), String> {
        let Some(path) = &self.path else {
            return Ok(());
        };
        let file = StateFile {
            format: FORMAT,
            axis: self.axis.clone(),
            history: self.history.clone(),
        };
        let text = serde_json::to_string_pretty(&file).map_err(|e| e.to_string())?;
        write_atomically(path, text.as_bytes())
            .map_err(|e| format!("cannot write the gains state file {}: {e}", path.display()))
    }
}

fn parse(
    text: &str,
    axis: &str,
    envelope: &GainEnvelope,
    law: &AnyLaw,
) -> Result<Vec<GainsEntry>, String> {
    let corrupt = |e: serde_json::Error| format!("corrupt: {e}");
    let f: StateFile = match serde_json::from_str::<serde_json::Value>(text)
        .map_err(corrupt)?
        .get("format")
        .and_then(|f| f.as_u64())
    {
        Some(1) => {
            let f: StateFile<EntryV1> = serde_json::from_str(text).map_err(corrupt)?;
            StateFile {
                format: FORMAT,
                axis: f.axis,
                history: f.history.into_iter().map(GainsEntry::from).collect(),
            }
        }
        _ => serde_json::from_str(text).map_err(corrupt)?,
    };
    if f.format != FORMAT {
        return Err(format!(
            "format {}, this daemon reads {FORMAT} and 1",
            f.format
        ));
    }
    if f.axis != axis {
        return Err(format!("it is axis {:?}'s, not {axis:?}'s", f.axis));
    }
    if let Some(e) = f.history.last() {
        checked(e, envelope, law)
            .map_err(|why| format!("its committed gains v{}: {why}", e.version))?;
    }
    Ok(f.history)
}

/// An entry's gains as the envelope checks them, with the override it was committed with.
fn checked(e: &GainsEntry, envelope: &GainEnvelope, law: &AnyLaw) -> Result<CheckedParams, String> {
    let params = e.params_of(law).map_err(|e| e.to_string())?;
    envelope
        .check_params(law, params, StabilityBound::overridden(e.past_limit))
        .map_err(|why| why.to_string())
}

/// Writes `bytes` to `path` through a temporary file beside it.
fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("json.tmp");
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        if let Some(dir) = path.parent() {
            std::fs::File::open(dir)?.sync_all()?;
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Now, ns since the Unix epoch.
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(version: u64, kappa: f64) -> GainsEntry {
        GainsEntry {
            version,
            params: [("kappa".to_string(), kappa), ("eps".to_string(), 0.01)].into(),
            cost_m2: Some(1e-7),
            unix_time_ns: 1,
            tool: "test".into(),
            past_limit: false,
        }
    }

    fn law() -> AnyLaw {
        let model = control::models::seed000();
        serde_json::from_str::<control::any_law::LawSpec>(
            r#"{"law":"ismc","mode":"smc","kappa":40.0,"eps":0.02}"#,
        )
        .unwrap()
        .build(model.period_s(), Some(&model))
        .unwrap()
    }

    fn kappa_of(s: &GainsStore, env: &GainEnvelope) -> Option<(f64, u64)> {
        s.committed(env, &law())
            .map(|(p, v)| (p.params().get("kappa").unwrap(), v))
    }

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gains-store-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn commits_survive_a_reopen_and_versions_go_on() {
        let d = dir("reopen");
        let env = GainEnvelope::default();
        let (mut s, opened) = GainsStore::open(Some(&d), "x", &env, &law());
        assert!(matches!(opened, Opened::Fresh(_)));
        assert_eq!(s.next_version(), 1);
        s.commit(entry(1, 50.0)).unwrap();
        s.commit(entry(4, 60.0)).unwrap();
        let (s, opened) = GainsStore::open(Some(&d), "x", &env, &law());
        assert!(matches!(opened, Opened::Committed(_)));
        assert_eq!(s.history().len(), 2);
        assert_eq!(kappa_of(&s, &env), Some((60.0, 4)));
        assert_eq!(s.next_version(), 5);
        assert!(!d.join("x.gains.json.tmp").exists());
    }

    #[test]
    fn a_corrupt_or_out_of_envelope_file_is_moved_aside_and_the_store_starts_empty() {
        let env = GainEnvelope::default();
        for (name, text) in [
            (
                "corrupt",
                "{\"format\": 1, \"axis\": \"x\", \"hist".to_string(),
            ),
            (
                "envelope",
                serde_json::to_string(&StateFile {
                    format: FORMAT,
                    axis: "x".into(),
                    history: vec![entry(2, 1e9)],
                })
                .unwrap(),
            ),
            (
                "axis",
                serde_json::to_string(&StateFile {
                    format: FORMAT,
                    axis: "y".into(),
                    history: vec![entry(2, 50.0)],
                })
                .unwrap(),
            ),
        ] {
            let d = dir(name);
            let path = d.join("x.gains.json");
            std::fs::write(&path, &text).unwrap();
            let (s, opened) = GainsStore::open(Some(&d), "x", &env, &law());
            let Opened::Rejected {
                aside: Some(aside),
                why,
                ..
            } = &opened
            else {
                panic!("{name}: {opened:?}");
            };
            assert_eq!(
                std::fs::read_to_string(aside).unwrap(),
                text,
                "{name}: kept whole"
            );
            assert!(!path.exists());
            assert!(kappa_of(&s, &env).is_none(), "{name}");
            assert!(opened.line().contains(&why.to_string()), "{name}");
        }
    }

    #[test]
    fn a_file_of_format_1_loads_as_ismcs_kappa_and_eps() {
        let d = dir("format1");
        let v1 = r#"{"format": 1, "axis": "x", "history": [{"version": 3, "kappa": 55.0,
            "eps": 0.01, "cost_m2": null, "unix_time_ns": 1, "tool": "t", "past_limit": false}]}"#;
        std::fs::write(d.join("x.gains.json"), v1).unwrap();
        let env = GainEnvelope::default();
        let (s, opened) = GainsStore::open(Some(&d), "x", &env, &law());
        assert!(matches!(opened, Opened::Committed(_)), "{opened:?}");
        assert_eq!(kappa_of(&s, &env), Some((55.0, 3)));
    }

    #[test]
    fn a_commit_that_cannot_be_written_leaves_the_history_as_it_was() {
        let d = dir("unwritable");
        let env = GainEnvelope::default();
        let (mut s, _) = GainsStore::open(Some(&d.join("missing")), "x", &env, &law());
        let e = s.commit(entry(1, 50.0)).unwrap_err();
        assert!(e.contains("cannot write the gains state file"), "{e}");
        assert!(s.history().is_empty());
        assert_eq!(s.next_version(), 1);
    }
}
