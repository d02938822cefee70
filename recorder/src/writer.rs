//! The writing side of a recording, apart from IPC: samples in, MCAP out. It encodes each
//! sample as JSON, tracks cycle numbers for gaps, writes the events it derives, rotates
//! files by size or duration, and closes every file with its summary.
//!
//! When writing fails (a full disk), the error says the operating system's reason and the
//! file is not left half-written: a file that holds no message is removed, one that does is
//! cut back to its last complete chunk and closed as a valid MCAP file (see [`Salvage`]).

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
                        from: ServoState::name_of(st).into(),
                        to: ServoState::name_of(t.state).into(),
                    });
                }
                self.state = Some(t.state);
            }
            Sample::Status(st) => {
                let fault = (st.last_fault, st.fault_cycle);
                // The status keeps the last fault after a reset: report each one once.
                if st.last_fault != FaultCause::None as u32 && self.fault != Some(fault) {
                    events.push(Event::Fault {
                        cycle: st.fault_cycle,
                        cause: FaultCause::name_of(st.last_fault).into(),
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
/// After a failed write it refuses every later one: the MCAP writer tries to finish the file
/// when dropped, and records appended after a partial one would make the file unreadable
/// past it.
struct CountingFile {
    file: File,
    // Shared with the part: the MCAP writer owns the file and lends no reference to it.
    bytes: Arc<AtomicU64>,
    failed: bool,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if self.failed {
            return Err(std::io::Error::other(
                "an earlier write to this file failed",
            ));
        }
        let n = self.file.write(buf).inspect_err(|_| self.failed = true)?;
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
    write_error(path, &e)
}

/// "cannot write PATH: REASON", with the operating system's reason for an I/O error (the
/// `mcap` crate's own text for it, "I/O error from writing, or reading a compression
/// stream", hides it).
pub fn write_error(path: &Path, e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!("cannot write {}: {io}", path.display()),
        e => format!("cannot write {}: {e}", path.display()),
    }
}

/// What became of a file whose writing failed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Salvage {
    /// It held no message (only the recorder's own header and metadata): removed.
    Removed,
    /// Cut back to its last complete record and closed (data end, footer, magic): a valid
    /// MCAP file without a summary, holding this many messages.
    Closed {
        /// Messages in it.
        messages: u64,
    },
    /// It holds messages but could not be closed; it reads up to its last complete record.
    Open {
        /// Messages in it.
        messages: u64,
        /// Why it could not be closed.
        reason: String,
    },
    /// Not a regular file (a device such as /dev/full): left alone.
    NotAFile,
}

impl Salvage {
    /// Makes the best of `path` after a failed write: see [`Salvage`].
    pub fn of(path: &Path) -> Salvage {
        if !std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_file()) {
            return Salvage::NotAFile;
        }
        let buf = std::fs::read(path).unwrap_or_default();
        let mut messages = 0u64;
        let end = crate::read::scan(&buf, |item| {
            messages += matches!(item, crate::read::Item::Message { .. }) as u64;
            true
        })
        .map(|r| r.end);
        if messages == 0 {
            return match std::fs::remove_file(path) {
                Ok(()) => Salvage::Removed,
                Err(e) => Salvage::Open {
                    messages,
                    reason: format!("cannot remove it: {e}"),
                },
            };
        }
        let cut = match end {
            Ok(crate::read::End::CutOff { at, .. }) => at,
            // Closed after all: the failure was not a write.
            _ => return Salvage::Closed { messages },
        };
        match close_at(path, cut) {
            Ok(()) => Salvage::Closed { messages },
            Err(e) => Salvage::Open {
                messages,
                reason: e.to_string(),
            },
        }
    }

    /// The sentence for the person, about `path`.
    pub fn describe(&self, path: &Path) -> String {
        let p = path.display();
        match self {
            Salvage::Removed => format!("nothing had been recorded, so {p} is removed"),
            Salvage::Closed { messages } => format!(
                "{p} is incomplete: it holds the {messages} messages written before the failure, closed as a valid MCAP file without an index (`recorder recover` writes a copy with one)"
            ),
            Salvage::Open { messages, reason } => format!(
                "{p} is incomplete and could not be closed ({reason}): it reads up to its last complete chunk, and `recorder recover` saves its {messages} messages"
            ),
            Salvage::NotAFile => format!("{p} is not a regular file and is left as it is"),
        }
    }
}

/// Truncates `path` to `at` (the end of its last complete record) and appends a data end,
/// a footer without summary, and the closing magic. Truncating first frees the space of the
/// cut-off record, so on a full disk the 50 bytes of the closure fit.
fn close_at(path: &Path, at: u64) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new().write(true).open(path)?;
    f.set_len(at)?;
    f.seek(SeekFrom::End(0))?;
    let mut tail = Vec::with_capacity(64);
    // Data end: opcode, length 4, data section CRC 0 ("not computed").
    tail.push(mcap::records::op::DATA_END);
    tail.extend(4u64.to_le_bytes());
    tail.extend(0u32.to_le_bytes());
    // Footer: opcode, length 20, no summary, no summary offsets, CRC 0.
    tail.push(mcap::records::op::FOOTER);
    tail.extend(20u64.to_le_bytes());
    tail.extend([0u8; 20]);
    tail.extend(crate::read::MAGIC);
    f.write_all(&tail)?;
    f.sync_all()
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
        self.start_part(file, &path).map_err(|e| {
            // The new file holds nothing: removed, or left alone if it is a device.
            format!("{e}; {}", Salvage::of(&path).describe(&path))
        })
    }

    /// Writes the header, schemas, channels and metadata of a new part.
    fn start_part(&mut self, file: File, path: &Path) -> Result<(), String> {
        let path = path.to_path_buf();
        let bytes = Arc::new(AtomicU64::new(0));
        let mut writer = write_options()
            .create(CountingFile {
                file,
                bytes: Arc::clone(&bytes),
                failed: false,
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

    /// Writes the summary and footer of the current part. The part stays current until
    /// that succeeded, so a failure leaves it for [`Self::abandon`].
    fn close_part(&mut self) -> Result<(), String> {
        let Some(p) = self.part.as_mut() else {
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
        self.part = None;
        Ok(())
    }

    /// Notes how many batches were waiting for the writer.
    pub fn note_backlog(&mut self, waiting: usize) {
        self.totals.max_backlog = self.totals.max_backlog.max(waiting);
    }

    /// Closes the current file (summary, footer) and returns the totals.
    pub fn finish(mut self) -> Result<Totals, String> {
        match self.close_part() {
            Ok(()) => Ok(std::mem::take(&mut self.totals)),
            Err(e) => Err(self.abandon(e)),
        }
    }

    /// After `error` (from [`Self::push`], [`Self::maybe_rotate`] or closing): makes the
    /// best of the current file ([`Salvage`]) and returns the error with what became of it.
    pub fn abandon(mut self, error: String) -> String {
        match self.salvage() {
            Some((path, s)) => format!("{error}; {}", s.describe(&path)),
            None => error,
        }
    }

    /// Drops the current part's MCAP writer (its own attempt to finish writes nothing after
    /// a failure) and salvages the file.
    fn salvage(&mut self) -> Option<(PathBuf, Salvage)> {
        let p = self.part.take()?;
        let path = p.path.clone();
        drop(p);
        let s = Salvage::of(&path);
        Some((path, s))
    }
}

impl Drop for RecordingWriter {
    /// A recording dropped unfinished (its set-up failed after the file was created, or the
    /// writer was never finished) leaves no empty file behind, and no half-written one.
    fn drop(&mut self) {
        if let Some((path, s)) = self.salvage() {
            if s != Salvage::Removed {
                tracing::warn!("the recording was not finished: {}", s.describe(&path));
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A scratch directory of this test process.
    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir()
            .join("recorder-unit")
            .join(format!("{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn trace(cycle: u64) -> Sample {
        Sample::Trace(ipc_types::TraceSample {
            cycle,
            timestamp_ns: cycle * 200_000,
            r_m: 0.1,
            v_mps: 0.0,
            a_mps2: 0.0,
            y_m: 1e-9 * cycle as f64,
            e_m: 0.0,
            sliding: 0.0,
            u_ff_n: 0.0,
            u_fb_n: 0.0,
            u_sw_n: 0.0,
            u_n: -20.0,
            gains_version: 0,
            profile_start_cycle: 0,
            state: 1,
            flags: 0,
            wake_ns: 0,
            command_delay_ns: 0,
            u_exc_n: 0.0,
        })
    }

    fn messages_in(path: &Path) -> (u64, crate::read::End) {
        let buf = std::fs::read(path).unwrap();
        let mut n = 0;
        let r = crate::read::scan(&buf, |i| {
            n += matches!(i, crate::read::Item::Message { .. }) as u64;
            true
        })
        .unwrap();
        (n, r.end)
    }

    #[test]
    fn a_full_device_is_named_with_the_os_reason_and_left_alone() {
        let full = Path::new("/dev/full");
        let Err(e) = RecordingWriter::create(full, "a", Rotation::default(), Vec::new()) else {
            panic!("writing to /dev/full succeeded");
        };
        assert!(
            e.starts_with("cannot write /dev/full: No space left on device (os error 28)"),
            "{e}"
        );
        assert!(
            e.ends_with("/dev/full is not a regular file and is left as it is"),
            "{e}"
        );
        assert!(std::fs::metadata(full).is_ok_and(|m| !m.is_file()));
    }

    #[test]
    fn an_unfinished_recording_without_messages_leaves_no_file() {
        let out = scratch("empty").join("run.mcap");
        let w = RecordingWriter::create(&out, "a", Rotation::default(), Vec::new()).unwrap();
        assert!(out.exists());
        drop(w);
        assert!(!out.exists());
    }

    #[test]
    fn a_file_cut_off_by_a_failed_write_is_closed_valid_at_its_last_complete_chunk() {
        let out = scratch("cut").join("run.mcap");
        let mut w = RecordingWriter::create(&out, "a", Rotation::default(), Vec::new()).unwrap();
        for c in 0..20_000 {
            w.push(&trace(c), c).unwrap();
        }
        w.finish().unwrap();
        let (all, _) = messages_in(&out);
        // What a failed write leaves: the data section up to the middle of a chunk.
        let buf = std::fs::read(&out).unwrap();
        let report = crate::read::scan(&buf, |_| true).unwrap();
        assert!(report.chunks >= 3, "{} chunks", report.chunks);
        let cut = buf.len() * 2 / 3;
        std::fs::write(&out, &buf[..cut]).unwrap();
        let (before, end) = messages_in(&out);
        assert!(matches!(end, crate::read::End::CutOff { .. }), "{end:?}");
        assert!(before > 0 && before < all, "{before} of {all}");

        assert_eq!(Salvage::of(&out), Salvage::Closed { messages: before });
        let (after, end) = messages_in(&out);
        assert_eq!(after, before);
        assert_eq!(end, crate::read::End::Complete { summary: false });
    }
}
