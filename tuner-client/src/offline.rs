//! Tuning from a recording: the trace and gains streams of an MCAP file, cut into the
//! experiments of a tuning session exactly as the live tuner cut them, and put through the
//! same update, so the result is the one the live tuner computed from the same samples.

use std::collections::BTreeMap;
use std::path::Path;

use control::ismc::wafer_exchange::WaferExchange;
use ipc_types::{ParamSet, TraceSample, trace_flags};
use recorder::codec::{Sample, Stream};
use recorder::read::{End, Item, load, scan};

use crate::experiment::{CutError, LawKnowledge, Shape, cut, drop_superseded};
use crate::tuning::{Row, Tuning};

/// What a recording holds for the tuner.
pub(crate) struct Recording {
    pub(crate) trace: Vec<TraceSample>,
    /// The parameters of each gains version the daemon accepted.
    pub(crate) gains: BTreeMap<u64, ParamSet>,
    pub(crate) rate_hz: Option<f64>,
    /// The daemon's clock (recordings before protocol 4 have none: not lockstep).
    pub(crate) clock: Option<String>,
    pub(crate) law: Option<String>,
    /// The daemon config's path and text.
    pub(crate) daemon_config: Option<(String, String)>,
}

impl Recording {
    /// The recordings `files`, read in order, as one: the trace (superseded records
    /// dropped) and the gains of all, the metadata of the first.
    pub(crate) fn read_all(
        files: &[std::path::PathBuf],
        skip_damaged: bool,
    ) -> Result<Recording, String> {
        let mut recs = files
            .iter()
            .map(|f| read(f, skip_damaged))
            .collect::<Result<Vec<_>, _>>()?
            .into_iter();
        let mut all = recs.next().ok_or("no recording given")?;
        for r in recs {
            all.trace.extend(r.trace);
            all.gains.extend(r.gains);
        }
        drop_superseded(&mut all.trace);
        Ok(all)
    }

    /// The daemon's rate.
    pub(crate) fn rate_hz(&self) -> Result<f64, String> {
        self.rate_hz.ok_or_else(|| {
            "the recording has no daemon metadata (its rate): was the daemon running?".into()
        })
    }

    /// Whether the plant waited for each command (a lockstep daemon).
    pub(crate) fn plant_waits(&self) -> bool {
        self.clock.as_deref() == Some("lockstep")
    }

    /// The trials a live session ran again, each with the version that did: a trial
    /// followed by the next trial of the very same parameters. The live tuner runs a trial it
    /// found disturbed again under a new version, also when what disturbed it (trace samples
    /// lost to the tuner) left the recording whole; otherwise neither law's tuner proposes the
    /// gains it just tried (where it would, it has converged and stops), so of such a run
    /// only the last is the experiment it took.
    pub(crate) fn repeated_trials(&self) -> BTreeMap<u64, u64> {
        let trials: Vec<u64> = self
            .trace
            .chunk_by(|a, b| a.gains_version == b.gains_version)
            .filter(|seg| seg[0].flags & trace_flags::TRIAL != 0)
            .map(|seg| seg[0].gains_version)
            .collect();
        trials
            .windows(2)
            .filter(|w| {
                let (a, b) = (self.gains.get(&w[0]), self.gains.get(&w[1]));
                w[0] != w[1] && a.is_some() && a == b
            })
            .map(|w| (w[0], w[1]))
            .collect()
    }

    /// Says why trial `v` (from `cycle`) is not an experiment offline if the live session ran
    /// it again.
    pub(crate) fn run_again(repeated: &BTreeMap<u64, u64>, v: u64, cycle: u64) -> bool {
        let Some(again) = repeated.get(&v) else {
            return false;
        };
        eprintln!(
            "tuner-client: gains version {v} (from cycle {cycle}): skipped: the live tuner ran it again as version {again}"
        );
        true
    }
}

/// Reads the tuner's streams of `path`. A damaged chunk is an error unless `skip_damaged`
/// (the experiments across the hole then fail their gap check and are skipped).
fn read(path: &Path, skip_damaged: bool) -> Result<Recording, String> {
    let buf = load(path)?;
    let mut rec = Recording {
        trace: Vec::new(),
        gains: BTreeMap::new(),
        rate_hz: None,
        clock: None,
        law: None,
        daemon_config: None,
    };
    let report = scan(&buf, |item| {
        match item {
            Item::Message { channel, data, .. } => match channel.stream.and_then(|s| {
                (s != Stream::Events)
                    .then(|| Sample::read(s, data))
                    .flatten()
            }) {
                Some(Sample::Trace(t)) => rec.trace.push(t),
                Some(Sample::Gains(g)) if g.accepted == 1 => {
                    rec.gains.insert(g.version, g.params);
                }
                _ => {}
            },
            Item::Metadata(m) if m.name == "daemon" => {
                rec.rate_hz = m.metadata.get("rate_hz").and_then(|r| r.parse().ok());
                rec.law = m.metadata.get("law").cloned();
                rec.clock = m.metadata.get("clock").cloned();
            }
            Item::Metadata(m) if m.name == "daemon.config" => {
                if let (Some(p), Some(t)) = (m.metadata.get("path"), m.metadata.get("toml")) {
                    rec.daemon_config = Some((p.clone(), t.clone()));
                }
            }
            _ => {}
        }
        true
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    if let Err(d) = report.intact() {
        if !skip_damaged {
            return Err(format!(
                "{}: {d}; `--skip-damaged` tunes from the rest, `recorder recover` saves every intact chunk",
                path.display()
            ));
        }
        for d in &d.0 {
            eprintln!("tuner-client: {}: skipped: {d}", path.display());
        }
    }
    if let End::CutOff { at, reason } = report.end {
        eprintln!(
            "tuner-client: {}: cut off at byte {at} ({reason}); using what came before",
            path.display()
        );
    }
    Ok(rec)
}

/// The updates of every ISMC tuning experiment in `rec`, with `knowledge` if given, else
/// the daemon config stored in the recording, else the shipped model.
pub fn offline(
    rec: Recording,
    knowledge: Option<LawKnowledge>,
    exp: &WaferExchange,
    beta: f64,
) -> Result<Vec<Row>, String> {
    if let Some(law) = rec.law.as_deref().filter(|l| !l.starts_with("ismc")) {
        return Err(format!(
            "the recorded daemon ran {law}: this is ISMC's offline tuning (PFVSTA's: --law pfvsta)"
        ));
    }
    let (rate_hz, plant_waits) = (rec.rate_hz()?, rec.plant_waits());
    let knowledge = match (knowledge, &rec.daemon_config) {
        (Some(k), _) => k,
        (None, Some((path, text))) => {
            let dir = Path::new(path).parent().unwrap_or(Path::new("."));
            LawKnowledge::from_daemon_config(text, dir)?
        }
        (None, None) => LawKnowledge::shipped(),
    };
    let repeated = rec.repeated_trials();
    let (trace, gains) = (rec.trace, rec.gains);
    let shape = Shape::of(exp, 1.0 / rate_hz, plant_waits, knowledge.model.mass_kg());
    let mut tuning = Tuning::new(&knowledge, crate::tuning::config(beta)?)?;
    let mut rows = Vec::new();
    // Every stretch of one gains version is a candidate experiment.
    for seg in trace.chunk_by(|a, b| a.gains_version == b.gains_version) {
        let v = seg[0].gains_version;
        if Recording::run_again(&repeated, v, seg[0].cycle) {
            continue;
        }
        // A reply without valid gains (another law) carries none to tune.
        let Some(g) = gains.get(&v).and_then(|p| crate::ipc::ismc_gains(p).ok()) else {
            eprintln!(
                "tuner-client: gains version {v}: not in the recording's gains stream; skipped"
            );
            continue;
        };
        match cut(seg, g, v, shape) {
            Ok(m) => rows.push(tuning.observe(&m)),
            Err(CutError::Incomplete(why)) => {
                eprintln!(
                    "tuner-client: gains version {v} (from cycle {}): not an experiment: {why}",
                    seg[0].cycle
                );
            }
            Err(e) => eprintln!(
                "tuner-client: gains version {v} (from cycle {}): skipped: {e}",
                seg[0].cycle
            ),
        }
    }
    if rows.is_empty() {
        return Err("no tuning experiment in the recording (a gains change followed by a move and its window)".into());
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A trace of `versions`, each 3 cycles of trial gains with `kappa` as given.
    fn recording(versions: &[(u64, f64)]) -> Recording {
        let mut rec = Recording {
            trace: Vec::new(),
            gains: BTreeMap::new(),
            rate_hz: Some(5000.0),
            clock: None,
            law: None,
            daemon_config: None,
        };
        for (i, &(v, kappa)) in versions.iter().enumerate() {
            let g = control::ismc::IsmcGains::new(kappa, 0.01).unwrap();
            rec.gains.insert(v, crate::ipc::ismc_params(g));
            for k in 0..3 {
                rec.trace.push(TraceSample {
                    cycle: (3 * i + k) as u64,
                    gains_version: v,
                    flags: trace_flags::TRIAL,
                    ..TraceSample::default()
                });
            }
        }
        rec
    }

    #[test]
    fn a_trial_followed_by_one_of_the_same_gains_was_run_again_and_only_the_last_counts() {
        // 3 and 4 repeat 2; 5 is new gains; 6 goes back to 2's gains, a new experiment.
        let rec = recording(&[(2, 50.0), (3, 50.0), (4, 50.0), (5, 60.0), (6, 50.0)]);
        let again = rec.repeated_trials();
        assert_eq!(again, BTreeMap::from([(2, 3), (3, 4)]));
        assert!(Recording::run_again(&again, 2, 0));
        assert!(!Recording::run_again(&again, 4, 6));
        assert!(!Recording::run_again(&again, 6, 12));
    }
}
