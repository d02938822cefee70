//! The committed gains and their history, kept in a state file so that a restart (systemd
//! restarts the daemon on a watchdog or a crash) comes back on them: JSON, written whole
//! and atomically (a temporary file, fsync, rename, fsync of the directory), so a crash or a
//! full disk leaves the old file or the new one, never half of one.

use std::io::Write;
use std::path::{Path, PathBuf};

use control::ismc::IsmcGains;
use serde::{Deserialize, Serialize};

use crate::config::{GainEnvelope, StabilityBound};

/// The format of the state file; another one is refused, not guessed at.
const FORMAT: u32 = 1;

/// One commit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainsEntry {
    /// The version the gains ran under.
    pub version: u64,
    /// κ, N.
    pub kappa: f64,
    /// ε, m/s.
    pub eps: f64,
    /// J a tuning session measured them at, m².
    pub cost_m2: Option<f64>,
    /// When, ns since the Unix epoch.
    pub unix_time_ns: u64,
    /// Who committed them.
    pub tool: String,
    /// Committed past the κ/ε stability bound (with the override).
    pub past_limit: bool,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile {
    format: u32,
    axis: String,
    /// Oldest first; the last is in force.
    history: Vec<GainsEntry>,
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
    /// another axis or format, or whose committed gains are outside `envelope` is moved
    /// aside and the store starts empty.
    pub fn open(dir: Option<&Path>, axis: &str, envelope: &GainEnvelope) -> (Self, Opened) {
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
        match parse(&text, axis, envelope) {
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

    /// The gains in force after a restart, and their version.
    pub fn committed(&self) -> Option<(IsmcGains, u64)> {
        let e = self.history.last()?;
        // Checked at `open` and at every commit.
        IsmcGains::new(e.kappa, e.eps).ok().map(|g| (g, e.version))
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

fn parse(text: &str, axis: &str, envelope: &GainEnvelope) -> Result<Vec<GainsEntry>, String> {
    let f: StateFile = serde_json::from_str(text).map_err(|e| format!("corrupt: {e}"))?;
    if f.format != FORMAT {
        return Err(format!("format {}, this daemon reads {FORMAT}", f.format));
    }
    if f.axis != axis {
        return Err(format!("it is axis {:?}'s, not {axis:?}'s", f.axis));
    }
    if let Some(e) = f.history.last() {
        let bound = StabilityBound::overridden(e.past_limit);
        envelope
            .check(e.kappa, e.eps, bound)
            .map_err(|why| format!("its committed gains v{}: {why}", e.version))?;
    }
    Ok(f.history)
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
            kappa,
            eps: 0.01,
            cost_m2: Some(1e-7),
            unix_time_ns: 1,
            tool: "test".into(),
            past_limit: false,
        }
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
        let (mut s, opened) = GainsStore::open(Some(&d), "x", &env);
        assert!(matches!(opened, Opened::Fresh(_)));
        assert_eq!(s.next_version(), 1);
        s.commit(entry(1, 50.0)).unwrap();
        s.commit(entry(4, 60.0)).unwrap();
        let (s, opened) = GainsStore::open(Some(&d), "x", &env);
        assert!(matches!(opened, Opened::Committed(_)));
        assert_eq!(s.history().len(), 2);
        assert_eq!(s.committed().map(|(g, v)| (g.kappa(), v)), Some((60.0, 4)));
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
                    format: 1,
                    axis: "x".into(),
                    history: vec![entry(2, 1e9)],
                })
                .unwrap(),
            ),
            (
                "axis",
                serde_json::to_string(&StateFile {
                    format: 1,
                    axis: "y".into(),
                    history: vec![entry(2, 50.0)],
                })
                .unwrap(),
            ),
        ] {
            let d = dir(name);
            let path = d.join("x.gains.json");
            std::fs::write(&path, &text).unwrap();
            let (s, opened) = GainsStore::open(Some(&d), "x", &env);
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
            assert!(s.committed().is_none(), "{name}");
            assert!(opened.line().contains(&why.to_string()), "{name}");
        }
    }

    #[test]
    fn a_commit_that_cannot_be_written_leaves_the_history_as_it_was() {
        let d = dir("unwritable");
        let env = GainEnvelope::default();
        let (mut s, _) = GainsStore::open(Some(&d.join("missing")), "x", &env);
        let e = s.commit(entry(1, 50.0)).unwrap_err();
        assert!(e.contains("cannot write the gains state file"), "{e}");
        assert!(s.history().is_empty());
        assert_eq!(s.next_version(), 1);
    }
}
