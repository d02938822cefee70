//! The writing side of a recording, apart from IPC: samples in, MCAP out. It encodes each
//! sample as JSON, tracks cycle numbers for gaps, writes the events it derives, rotates
//! files by size or duration, and closes every file with its summary.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ipc_types::{FaultCause, ServoState};
use mcap::records::{MessageHeader, Metadata};

use crate::codec::{Event, Sample, Stream};

/// Uncompressed bytes per chunk: at 5 kHz about half a second of every stream, which is what
/// a kill -9 can lose, and large enough that zstd compresses the repeated JSON keys well.
pub const CHUNK_BYTES: u64 = 1 << 20;

/// When a recording moves on to a new file.
#[derive(Debug, Clone, Copy, Default)]
pub struct Rotation {
    /// After this many bytes in one file (checked at chunk boundaries).
    pub max_bytes: Option<u64>,
    /// After this long in one file.
    pub max_duration: Option<Duration>,
}

impl Rotation {
    fn enabled(&self) -> bool {
        self.max_bytes.is_some() || self.max_duration.is_some()
    }
}

/// Per-stream counts of a recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct StreamCounts {
    /// Messages written.
    pub messages: u64,
    /// Forward jumps of the cycle number.
    pub gaps: u64,
    /// Cycles missing in those jumps.
    pub missing: u64,
    /// Samples whose cycle was not after the previous one (the daemon repeats a cycle it
    /// had no sample for; a restarted plant starts again from 0).
    pub repeats: u64,
}

/// What a recording wrote, summed over its files.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Totals {
    /// The files, in order.
    pub files: Vec<PathBuf>,
    /// Counts per stream name.
    pub streams: BTreeMap<&'static str, StreamCounts>,
    /// Largest number of batches waiting for the writer (0 or 1: it kept up).
    pub max_backlog: usize,
}

/// Cycle-number tracking of one stream.
#[derive(Debug, Default)]
struct Seq {
    last: Option<u64>,
}

impl Seq {
    /// Returns the gap `(after, next)` if `cycle` skips cycles, and whether it repeats.
    fn observe(&mut self, cycle: u64) -> (Option<(u64, u64)>, bool) {
        let r = match self.last {
            Some(last) if cycle > last.saturating_add(1) => (Some((last, cycle)), false),
            Some(last) if cycle <= last => (None, true),
            _ => (None, false),
        };
        self.last = Some(cycle);
        r
    }
}

/// Derives events from the streams: gaps, gains and state changes, faults.
#[derive(Debug, Default)]
struct Tracker {
    seqs: BTreeMap<Stream, Seq>,
    gains_version: Option<u64>,
    state: Option<u32>,
    fault: Option<(u32, u64)>,
}

impl Tracker {
    fn observe(&mut self, s: &Sample, counts: &mut StreamCounts, events: &mut Vec<Event>) {
        let cycle = match s {
            Sample::Trace(t) => Some(t.cycle),
            Sample::Encoder(e) => Some(e.cycle),
            Sample::Command(c) => Some(c.cycle),
            Sample::Setpoint(p) => Some(p.cycle),
            // The status carries the loop's cycle at ~10 Hz, the gains reply the cycle of
            // the reply: not sequences.
            Sample::Status(_) | Sample::Gains(_) => None,
        };
        if let Some(cycle) = cycle {
            let (gap, repeat) = self.seqs.entry(s.stream()).or_default().observe(cycle);
            if let Some((after, next)) = gap {
                counts.gaps += 1;
                counts.missing += next - after - 1;
                // The command is sampled from a blackboard (the newest value), so a missed
                // update is counted but loses nothing: the trace carries every command.
                if s.stream() != Stream::Command {
                    events.push(Event::Gap {
                        stream: s.stream().name().into(),
                        after_cycle: after,
                        next_cycle: next,
                        missing: next - after - 1,
                    });
                }
            }
            counts.repeats += repeat as u64;
        }
        match s {
            Sample::Trace(t) => {
                if let Some(v) = self.gains_version.filter(|&v| v != t.gains_version) {
                    events.push(Event::GainsChange {
                        cycle: t.cycle,
                        from_version: v,
                        to_version: t.gains_version,
                    });
                }
                self.gains_version = Some(t.gains_version);
                if let Some(st) = self.state.filter(|&st| st != t.state) {
                    events.push(Event::StateChange {
                        cycle: t.cycle,
                        from: ServoState::from_u32(st).name().into(),
                        to: ServoState::from_u32(t.state).name().into(),
                    });
                }
                self.state = Some(t.state);
            }
            Sample::Status(st) => {
                let fault = (st.last_fault, st.fault_cycle);
                let cause = FaultCause::from_u32(st.last_fault);
                // The status keeps the last fault after a reset: report each one once.
                if cause != FaultCause::None && self.fault != Some(fault) {
                    events.push(Event::Fault {
                        cycle: st.fault_cycle,
                        cause: cause.name().into(),
                        detail: ipc_types::get_str(&st.fault_detail).into(),
                    });
                }
                self.fault = Some(fault);
            }
            _ => {}
        }
    }
}

/// A `File` that counts what has been written to it. Writes go straight to the kernel (no
/// user-space buffer), so every chunk the MCAP writer has finished survives a kill -9.
struct CountingFile {
    file: File,
    // Shared with the part: the MCAP writer owns the file and lends no reference to it.
    bytes: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

/// The MCAP writer settings of every recording: zstd chunks, a summary with chunk indexes
/// and statistics, and each chunk written in one piece (`disable_seeking` makes the writer
/// assemble a chunk in memory instead of patching its header afterwards, so a crash leaves
/// complete chunks and at most one cut-off record at the end).
pub fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(CHUNK_BYTES))
        .disable_seeking(true)
        .compression_threads(0)
        .profile("")
        .library(format!("servo recorder {}", env!("CARGO_PKG_VERSION")))
}

struct Part {
    writer: mcap::Writer<CountingFile>,
    path: PathBuf,
    channels: BTreeMap<Stream, u16>,
    sequence: BTreeMap<Stream, u32>,
    opened: Instant,
    counts: BTreeMap<Stream, StreamCounts>,
    bytes: Arc<AtomicU64>,
}

/// Writes a recording of one axis: one file, or a numbered series of files when rotating.
pub struct RecordingWriter {
    out: PathBuf,
    axis: String,
    rotation: Rotation,
    metadata: Vec<Metadata>,
    part: Option<Part>,
    index: usize,
    tracker: Tracker,
    totals: Totals,
    json: Vec<u8>,
    events: Vec<Event>,
    /// The newest gains reply, repeated at the start of every later file so each file says
    /// which gains its trace ran with.
    gains: Option<(Sample, u64)>,
}

fn mcap_err(path: &Path, e: mcap::McapError) -> String {
    format!("cannot write {}: {e}", path.display())
}

impl RecordingWriter {
    /// Opens the first file. `metadata` is written at the start of every file (the
    /// recorder's and the daemon's identity); `out` is the file, or with rotation the
    /// pattern `<stem>-000.mcap`, `<stem>-001.mcap`, ...
    pub fn create(
        out: &Path,
        axis: &str,
        rotation: Rotation,
        metadata: Vec<Metadata>,
    ) -> Result<Self, String> {
        let mut w = Self {
            out: out.to_path_buf(),
            axis: axis.into(),
            rotation,
            metadata,
            part: None,
            index: 0,
            tracker: Tracker::default(),
            totals: Totals::default(),
            json: Vec::with_capacity(1024),
            events: Vec::new(),
            gains: None,
        };
        w.open_part()?;
        Ok(w)
    }

    fn part_path(&self) -> PathBuf {
        if !self.rotation.enabled() {
            return self.out.clone();
        }
        let stem = self
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recording".into());
        let ext = self
            .out
            .extension()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "mcap".into());
        self.out
            .with_file_name(format!("{stem}-{:03}.{ext}", self.index))
    }

    fn open_part(&mut self) -> Result<(), String> {
        let path = self.part_path();
        let file =
            File::create(&path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let bytes = Arc::new(AtomicU64::new(0));
        let mut writer = write_options()
            .create(CountingFile {
                file,
                bytes: Arc::clone(&bytes),
            })
            .map_err(|e| mcap_err(&path, e))?;
        let mut channels = BTreeMap::new();
        for s in Stream::ALL {
            let schema = serde_json::to_vec(&s.schema()).unwrap_or_default();
            let schema_id = writer
                .add_schema(s.schema_name(), "jsonschema", &schema)
                .map_err(|e| mcap_err(&path, e))?;
            let meta = BTreeMap::from([
                ("axis".to_string(), self.axis.clone()),
                ("stream".to_string(), s.name().to_string()),
            ]);
            let id = writer
                .add_channel(schema_id, &s.topic(&self.axis), "json", &meta)
                .map_err(|e| mcap_err(&path, e))?;
            channels.insert(s, id);
        }
        for m in &self.metadata {
            let mut m = m.clone();
            if m.name == "recorder" {
                m.metadata.insert("part".into(), self.index.to_string());
            }
            writer.write_metadata(&m).map_err(|e| mcap_err(&path, e))?;
        }
        self.totals.files.push(path.clone());
        self.part = Some(Part {
            writer,
            path,
            channels,
            sequence: BTreeMap::new(),
            opened: Instant::now(),
            counts: BTreeMap::new(),
            bytes,
        });
        Ok(())
    }

    /// Adds a metadata record now and at the start of every later file (e.g. the daemon's
    /// identity, once its first status arrived).
    pub fn add_metadata(&mut self, m: Metadata) -> Result<(), String> {
        if let Some(p) = self.part.as_mut() {
            p.writer
                .write_metadata(&m)
                .map_err(|e| mcap_err(&p.path, e))?;
        }
        self.metadata.push(m);
        Ok(())
    }

    /// Writes one sample received at `recv_ns`, and the events it reveals.
    pub fn push(&mut self, sample: &Sample, recv_ns: u64) -> Result<(), String> {
        let Some(p) = self.part.as_mut() else {
            return Err("the recording is closed".into());
        };
        let stream = sample.stream();
        let counts = p.counts.entry(stream).or_default();
        self.tracker.observe(sample, counts, &mut self.events);
        counts.messages += 1;
        self.json.clear();
        sample.write(&mut self.json);
        if let Sample::Gains(_) = sample {
            self.gains = Some((sample.clone(), recv_ns));
        }
        let log_time = sample.timestamp_ns();
        write_message(p, stream, log_time, recv_ns, &self.json)?;
        for ev in self.events.drain(..) {
            self.json.clear();
            let _ = serde_json::to_writer(&mut self.json, &ev);
            p.counts.entry(Stream::Events).or_default().messages += 1;
            write_message(p, Stream::Events, log_time, recv_ns, &self.json)?;
        }
        Ok(())
    }

    /// Moves on to the next file if this one is past its size or duration. Called between
    /// batches.
    pub fn maybe_rotate(&mut self) -> Result<(), String> {
        let Some(p) = self.part.as_ref() else {
            return Ok(());
        };
        let by_size = self
            .rotation
            .max_bytes
            .is_some_and(|max| p.bytes.load(Ordering::Relaxed) >= max);
        let by_time = self
            .rotation
            .max_duration
            .is_some_and(|max| p.opened.elapsed() >= max);
        if by_size || by_time {
            self.close_part()?;
            self.index += 1;
            self.open_part()?;
            if let (Some((g, recv_ns)), Some(p)) = (&self.gains, self.part.as_mut()) {
                self.json.clear();
                g.write(&mut self.json);
                p.counts.entry(Stream::Gains).or_default().messages += 1;
                write_message(p, Stream::Gains, g.timestamp_ns(), *recv_ns, &self.json)?;
            }
        }
        Ok(())
    }

    fn close_part(&mut self) -> Result<(), String> {
        let Some(mut p) = self.part.take() else {
            return Ok(());
        };
        let mut summary = BTreeMap::new();
        for s in Stream::ALL {
            let c = p.counts.get(&s).copied().unwrap_or_default();
            let t = self.totals.streams.entry(s.name()).or_default();
            t.messages += c.messages;
            t.gaps += c.gaps;
            t.missing += c.missing;
            t.repeats += c.repeats;
            summary.insert(
                s.name().to_string(),
                serde_json::to_string(&c).unwrap_or_default(),
            );
        }
        p.writer
            .write_metadata(&Metadata {
                name: "recorder.summary".into(),
                metadata: summary,
            })
            .map_err(|e| mcap_err(&p.path, e))?;
        p.writer.finish().map_err(|e| mcap_err(&p.path, e))?;
        Ok(())
    }

    /// Notes how many batches were waiting for the writer.
    pub fn note_backlog(&mut self, waiting: usize) {
        self.totals.max_backlog = self.totals.max_backlog.max(waiting);
    }

    /// Closes the current file (summary, footer) and returns the totals.
    pub fn finish(mut self) -> Result<Totals, String> {
        self.close_part()?;
        Ok(std::mem::take(&mut self.totals))
    }
}

fn write_message(
    p: &mut Part,
    stream: Stream,
    log_time: u64,
    publish_time: u64,
    data: &[u8],
) -> Result<(), String> {
    let seq = p.sequence.entry(stream).or_insert(0);
    *seq = seq.wrapping_add(1);
    let header = MessageHeader {
        channel_id: p.channels[&stream],
        sequence: *seq,
        log_time,
        publish_time,
    };
    p.writer
        .write_to_known_channel(&header, data)
        .map_err(|e| mcap_err(&p.path, e))
}
