//! `recorder info`: what a recording holds — channels, message counts, time range, gaps,
//! gains changes, state changes and faults — from a complete file or, as far as it goes,
//! from one cut off by a crash.

use std::collections::BTreeMap;
use std::path::Path;

use ipc_types::GainsReply;
use serde::Serialize;

use crate::codec::{Event, Sample, Stream};
use crate::read::{ChannelInfo, Damage, End, Item, ScanReport, scan};

/// Events of one kind listed in full; beyond this only counted.
const LISTED: usize = 50;

/// One channel of a recording.
#[derive(Debug, Clone, Serialize)]
pub struct ChannelSummary {
    /// Topic.
    pub topic: String,
    /// Schema name (`servo.TraceSample`, ...).
    pub schema: String,
    /// Schema encoding / message encoding.
    pub encoding: String,
    /// Messages read.
    pub messages: u64,
    /// First and last log time, ns (CLOCK_MONOTONIC of the sender).
    pub log_time_ns: Option<(u64, u64)>,
}

/// Everything `info` reports.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FileInfo {
    /// The file.
    pub file: String,
    /// Its size, bytes.
    pub bytes: u64,
    /// True if the file was closed properly (footer and closing magic).
    pub complete: bool,
    /// True if it has a summary section (index and statistics).
    pub summary: bool,
    /// For a cut-off file: where the readable part ends and why.
    pub truncated: Option<Truncation>,
    /// Damaged parts that were skipped (what is shown is the rest).
    pub damaged: Vec<Damage>,
    /// Complete chunks.
    pub chunks: u64,
    /// Metadata records by name (a later record of the same name replaces an earlier one).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Channels by id order.
    pub channels: Vec<ChannelSummary>,
    /// Messages in all channels.
    pub messages: u64,
    /// First and last log time over all channels, ns.
    pub log_time_ns: Option<(u64, u64)>,
    /// Duration between them, s.
    pub duration_s: f64,
    /// Gaps per stream: (count, missing cycles).
    pub gaps: BTreeMap<String, (u64, u64)>,
    /// The first gap events.
    pub gap_events: Vec<Event>,
    /// Gains changes (the first ones).
    pub gains_changes: Vec<Event>,
    /// The gains behind each version, as the daemon reported them.
    pub gains: Vec<GainsValues>,
    /// State changes (the first ones) and their total.
    pub state_changes: Vec<Event>,
    /// All state changes.
    pub state_change_count: u64,
    /// Faults (the first ones).
    pub faults: Vec<Event>,
}

/// The gains of one version.
#[derive(Debug, Clone, Serialize)]
pub struct GainsValues {
    /// Version (0 = the configured ones).
    pub version: u64,
    /// First cycle computed with them.
    pub effective_cycle: u64,
    /// The law's parameters by name (`kappa`, `eps` for ISMC).
    #[serde(flatten)]
    pub params: std::collections::BTreeMap<String, f64>,
}

/// Where a cut-off file stops.
#[derive(Debug, Clone, Serialize)]
pub struct Truncation {
    /// Byte offset of the first unreadable record.
    pub offset: u64,
    /// Why.
    pub reason: String,
}

fn widen(r: &mut Option<(u64, u64)>, t: u64) {
    *r = Some(match *r {
        None => (t, t),
        Some((a, b)) => (a.min(t), b.max(t)),
    });
}

/// Reads `path` and summarises it.
pub fn info(path: &Path) -> Result<FileInfo, String> {
    let buf = crate::read::load(path)?;
    let shown = path.display().to_string();
    let mut fi = FileInfo {
        file: shown.clone(),
        bytes: buf.len() as u64,
        ..FileInfo::default()
    };
    // Channel id -> its place in `fi.channels`.
    let mut index: BTreeMap<u16, usize> = BTreeMap::new();
    let report = scan(&buf, |item| {
        match item {
            Item::Channel(c) => {
                index.insert(c.id, fi.channels.len());
                fi.channels.push(channel_summary(&c));
            }
            Item::Message {
                channel,
                header,
                data,
            } => note_message(
                &mut fi,
                index.get(&channel.id).copied(),
                channel,
                header.log_time,
                data,
            ),
            Item::Metadata(m) => {
                fi.metadata.insert(m.name.clone(), m.metadata.clone());
            }
            Item::ChunkEnd => {}
        }
        true
    })
    .map_err(|e| format!("{shown}: {e}"))?;
    note_end(&mut fi, report);
    Ok(fi)
}

/// A channel as defined, before its messages are counted.
fn channel_summary(c: &ChannelInfo) -> ChannelSummary {
    let (schema, encoding) = match &c.schema {
        Some((name, enc, _)) => (name.clone(), format!("{enc}/{}", c.message_encoding)),
        None => (String::new(), c.message_encoding.clone()),
    };
    ChannelSummary {
        topic: c.topic.clone(),
        schema,
        encoding,
        messages: 0,
        log_time_ns: None,
    }
}

/// Counts a message (in its channel, at `slot` in `fi.channels`, if it was defined) and
/// takes in what gains and event messages say.
fn note_message(
    fi: &mut FileInfo,
    slot: Option<usize>,
    channel: &ChannelInfo,
    log_time: u64,
    data: &[u8],
) {
    if let Some(i) = slot {
        let ch = &mut fi.channels[i];
        ch.messages += 1;
        widen(&mut ch.log_time_ns, log_time);
    }
    fi.messages += 1;
    widen(&mut fi.log_time_ns, log_time);
    if channel.stream == Some(Stream::Gains) {
        if let Some(Sample::Gains(g)) = Sample::read(Stream::Gains, data) {
            note_gains(fi, &g);
        }
    }
    if channel.stream == Some(Stream::Events) {
        if let Ok(ev) = serde_json::from_slice::<Event>(data) {
            note_event(fi, ev);
        }
    }
}

/// The gains of a version not seen before.
fn note_gains(fi: &mut FileInfo, g: &GainsReply) {
    if !fi.gains.iter().any(|v| v.version == g.version) {
        fi.gains.push(GainsValues {
            version: g.version,
            effective_cycle: g.effective_cycle,
            params: g.params.iter().map(|(n, v)| (n.to_string(), v)).collect(),
        });
    }
}

/// What the scan found about the file as a whole.
fn note_end(fi: &mut FileInfo, report: ScanReport) {
    fi.chunks = report.chunks;
    fi.damaged = report.damage;
    match report.end {
        End::Complete { summary } => {
            fi.complete = true;
            fi.summary = summary;
        }
        End::CutOff { at, reason } => fi.truncated = Some(Truncation { offset: at, reason }),
    }
    if let Some((a, b)) = fi.log_time_ns {
        fi.duration_s = (b - a) as f64 * 1e-9;
    }
}

fn note_event(fi: &mut FileInfo, ev: Event) {
    match &ev {
        Event::Gap {
            stream, missing, ..
        } => {
            let g = fi.gaps.entry(stream.clone()).or_default();
            g.0 += 1;
            g.1 += missing;
            if fi.gap_events.len() < LISTED {
                fi.gap_events.push(ev);
            }
        }
        Event::GainsChange { .. } => {
            if fi.gains_changes.len() < LISTED {
                fi.gains_changes.push(ev);
            }
        }
        Event::StateChange { .. } => {
            fi.state_change_count += 1;
            if fi.state_changes.len() < LISTED {
                fi.state_changes.push(ev);
            }
        }
        Event::Fault { .. } => {
            if fi.faults.len() < LISTED {
                fi.faults.push(ev);
            }
        }
    }
}

/// The text form of `info`.
pub fn render(fi: &FileInfo) -> String {
    let mut s = String::new();
    let mut line = |l: String| {
        s.push_str(&l);
        s.push('\n');
    };
    render_file(fi, &mut line);
    render_origin(fi, &mut line);
    render_contents(fi, &mut line);
    render_gaps(fi, &mut line);
    render_gains(fi, &mut line);
    render_states(fi, &mut line);
    render_faults(fi, &mut line);
    s
}

/// The file, whether it is whole and what was skipped.
fn render_file(fi: &FileInfo, line: &mut impl FnMut(String)) {
    line(format!(
        "file:      {} ({} bytes, {} chunks)",
        fi.file, fi.bytes, fi.chunks
    ));
    match &fi.truncated {
        None => line(format!(
            "state:     complete{}",
            if fi.summary {
                ", with summary"
            } else {
                ", no summary"
            }
        )),
        Some(t) => line(format!(
            "state:     TRUNCATED at byte {}: {}; what follows is the readable part (`recorder recover` writes it to a valid file)",
            t.offset, t.reason
        )),
    }
    for d in &fi.damaged {
        line(format!("damaged:   {d}; skipped, what follows is the rest"));
    }
}

/// Who recorded it, from the metadata.
fn render_origin(fi: &FileInfo, line: &mut impl FnMut(String)) {
    if let Some(r) = fi.metadata.get("recorder") {
        let get = |k: &str| r.get(k).map(String::as_str).unwrap_or("?");
        line(format!(
            "recorded:  axis {}, {}, protocol {}",
            get("axis"),
            get("software"),
            get("protocol")
        ));
    }
    if let Some(d) = fi.metadata.get("daemon") {
        let get = |k: &str| d.get(k).map(String::as_str).unwrap_or("?");
        line(format!(
            "daemon:    law {}, {} Hz, {} clock, real-time {}",
            get("law"),
            get("rate_hz"),
            get("clock"),
            get("realtime_ok")
        ));
    }
    if let Some(c) = fi.metadata.get("daemon.config") {
        line(format!(
            "config:    {} (in metadata \"daemon.config\")",
            c.get("path").map(String::as_str).unwrap_or("?")
        ));
    }
}

/// Time range, message count and channels.
fn render_contents(fi: &FileInfo, line: &mut impl FnMut(String)) {
    match fi.log_time_ns {
        Some((a, b)) => line(format!(
            "time:      {a} .. {b} ns (CLOCK_MONOTONIC), {:.3} s",
            fi.duration_s
        )),
        None => line("time:      no messages".into()),
    }
    line(format!("messages:  {}", fi.messages));
    line("channels:".into());
    for c in &fi.channels {
        line(format!(
            "  {:<32} {:>10}  {} ({})",
            c.topic, c.messages, c.schema, c.encoding
        ));
    }
}

fn render_gaps(fi: &FileInfo, line: &mut impl FnMut(String)) {
    if fi.gaps.is_empty() {
        line("gaps:      none".into());
    } else {
        let g: Vec<String> = fi
            .gaps
            .iter()
            .map(|(k, (n, m))| format!("{k} {n} ({m} cycles)"))
            .collect();
        line(format!("gaps:      {}", g.join(", ")));
        for ev in &fi.gap_events {
            if let Event::Gap {
                stream,
                after_cycle,
                next_cycle,
                missing,
            } = ev
            {
                line(format!(
                    "  {stream}: {missing} missing between cycles {after_cycle} and {next_cycle}"
                ));
            }
        }
    }
}

/// The gains changes and the values of each version.
fn render_gains(fi: &FileInfo, line: &mut impl FnMut(String)) {
    line(format!("gains:     {} changes", fi.gains_changes.len()));
    for ev in &fi.gains_changes {
        if let Event::GainsChange {
            cycle,
            from_version,
            to_version,
        } = ev
        {
            line(format!(
                "  cycle {cycle}: version {from_version} -> {to_version}"
            ));
        }
    }
    for g in &fi.gains {
        let params: Vec<String> = g.params.iter().map(|(n, v)| format!("{n} {v}")).collect();
        line(format!(
            "  version {}: {}, from cycle {}",
            g.version,
            params.join(" "),
            g.effective_cycle
        ));
    }
}

fn render_states(fi: &FileInfo, line: &mut impl FnMut(String)) {
    line(format!("states:    {} changes", fi.state_change_count));
    for ev in &fi.state_changes {
        if let Event::StateChange { cycle, from, to } = ev {
            line(format!("  cycle {cycle}: {from} -> {to}"));
        }
    }
}

fn render_faults(fi: &FileInfo, line: &mut impl FnMut(String)) {
    line(format!("faults:    {}", fi.faults.len()));
    for ev in &fi.faults {
        if let Event::Fault {
            cycle,
            cause,
            detail,
        } = ev
        {
            line(format!("  cycle {cycle}: {cause} ({detail})"));
        }
    }
}
