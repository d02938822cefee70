//! `recorder record`: subscribes to every stream of an axis and writes them to MCAP.
//!
//! Two threads. The receive loop polls every subscriber (a blocking wake-up costs 20-27 µs on
//! this machine, a poll under 1 µs), drains whatever arrived into one batch and hands it to
//! the writer thread over an unbounded channel, so encoding, compression and disk never stall
//! the receive side; the subscribers' buffers (8192 samples, 1.6 s at 5 kHz) cover the
//! receive loop's own scheduling delays. The writer thread encodes, tracks gaps and writes.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use ipc_types::services::{self, CommandReader, RECORD_BUFFER};
use ipc_types::{
    AxisPorts, EncoderSample, PROTOCOL_VERSION, SetpointSample, StatusSample, TraceSample,
};
use mcap::records::Metadata;

use crate::codec::Sample;
use crate::writer::{RecordingWriter, Rotation, Totals};

/// How long the receive loop sleeps when a round found nothing. With the default 50 µs timer
/// slack it wakes every ~70 µs: about three polls per 5 kHz cycle.
const IDLE_SLEEP: Duration = Duration::from_micros(20);

/// What to record and where.
#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// The axis.
    pub axis: String,
    /// The output file (or the pattern of the rotated files).
    pub out: PathBuf,
    /// When to start a new file.
    pub rotation: Rotation,
    /// The daemon's config file, stored in the recording's metadata.
    pub daemon_config: Option<PathBuf>,
}

/// Samples received in one round of the loop, with their receive times (ns).
type Batch = Vec<(Sample, u64)>;

fn unix_ns() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0)
}

/// The metadata every file starts with: the recorder, and the daemon's config if given.
fn start_metadata(cfg: &RecordConfig) -> Result<Vec<Metadata>, String> {
    let mut out = vec![Metadata {
        name: "recorder".into(),
        metadata: BTreeMap::from([
            ("axis".into(), cfg.axis.clone()),
            ("software".into(), format!("recorder {}", env!("CARGO_PKG_VERSION"))),
            ("protocol".into(), PROTOCOL_VERSION.to_string()),
            (
                "clock".into(),
                "log_time: the message's own CLOCK_MONOTONIC timestamp; publish_time: CLOCK_MONOTONIC at receipt".into(),
            ),
            ("monotonic_at_start_ns".into(), servo_rt::now_ns().to_string()),
            ("unix_at_start_ns".into(), unix_ns().to_string()),
        ]),
    }];
    if let Some(path) = &cfg.daemon_config {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("--daemon-config {}: {e}", path.display()))?;
        out.push(Metadata {
            name: "daemon.config".into(),
            metadata: BTreeMap::from([
                ("path".into(), path.display().to_string()),
                ("toml".into(), text),
            ]),
        });
    }
    Ok(out)
}

/// The daemon's identity, from its first status.
fn daemon_metadata(s: &ipc_types::StatusSample) -> Metadata {
    Metadata {
        name: "daemon".into(),
        metadata: BTreeMap::from([
            ("law".into(), s.law_name()),
            ("rate_hz".into(), s.rate_hz.to_string()),
            (
                "clock".into(),
                ipc_types::ClockKind::name_of(s.clock).to_string(),
            ),
            ("protocol".into(), s.protocol.to_string()),
            ("realtime_ok".into(), (s.realtime_ok == 1).to_string()),
        ]),
    }
}

/// Records until `stop` is set (SIGINT/SIGTERM), then closes the file properly.
pub fn record(cfg: &RecordConfig, stop: &AtomicBool) -> Result<Totals, String> {
    let axis = cfg.axis.as_str();
    let writer = RecordingWriter::create(&cfg.out, axis, cfg.rotation, start_metadata(cfg)?)?;
    let node = services::node(&format!("recorder.{axis}")).map_err(|e| e.to_string())?;
    let mut sources = Sources::open(&node, axis)?;

    // Tests and operators wait for this line: from here on nothing published is missed.
    tracing::info!("recording axis {axis} to {}", cfg.out.display());
    let (tx, rx) = crossbeam_channel::unbounded::<Batch>();
    let failed = Arc::new(AtomicBool::new(false));
    let writer_thread = spawn_writer(writer, rx, Arc::clone(&failed))?;

    let mut batch: Batch = Vec::with_capacity(1024);
    let mut ipc_error = None;
    while !stop.load(Ordering::Relaxed) && !failed.load(Ordering::Relaxed) {
        if let Err(err) = sources.poll(&node, axis, &mut batch) {
            ipc_error = Some(err);
            break;
        }
        if batch.is_empty() {
            std::thread::sleep(IDLE_SLEEP);
        } else {
            let full = std::mem::replace(&mut batch, Vec::with_capacity(1024));
            if tx.send(full).is_err() {
                break;
            }
        }
    }
    drop(tx);
    let totals = writer_thread
        .join()
        .map_err(|_| "the writer thread panicked".to_string())??;
    match ipc_error {
        Some(err) => Err(err),
        None => Ok(totals),
    }
}

/// Starts the writer thread on `rx`; it sets `failed` when it gives up, so the receive loop
/// stops too.
fn spawn_writer(
    writer: RecordingWriter,
    rx: crossbeam_channel::Receiver<Batch>,
    failed: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<Result<Totals, String>>, String> {
    std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || {
            let r = write_loop(writer, &rx);
            if r.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            r
        })
        .map_err(|e| format!("cannot start the writer thread: {e}"))
}

/// Everything the receive loop polls for a batch.
struct Sources {
    trace: Subscriber<ipc::Service, TraceSample, ()>,
    encoder: Subscriber<ipc::Service, EncoderSample, ()>,
    setpoint: Subscriber<ipc::Service, SetpointSample, ()>,
    status: Subscriber<ipc::Service, StatusSample, ()>,
    command: CommandWatch,
    gains: GainsWatch,
}

impl Sources {
    fn open(node: &Node<ipc::Service>, axis: &str) -> Result<Self, String> {
        let e = |e: ipc_types::IpcError| e.to_string();
        let ports = || AxisPorts::new(node, axis);
        Ok(Self {
            trace: ports().trace().subscriber().map_err(e)?,
            encoder: ports()
                .encoder()
                .subscriber_with_buffer(RECORD_BUFFER)
                .map_err(e)?,
            setpoint: ports()
                .setpoint()
                .subscriber_with_buffer(RECORD_BUFFER)
                .map_err(e)?,
            status: ports().status().subscriber().map_err(e)?,
            command: CommandWatch {
                reader: ports().command().reader().map_err(e)?,
                last: None,
                last_try: Instant::now(),
            },
            gains: GainsWatch::default(),
        })
    }

    /// One round: whatever arrived on every stream goes into `batch`.
    fn poll(
        &mut self,
        node: &Node<ipc::Service>,
        axis: &str,
        batch: &mut Batch,
    ) -> Result<(), String> {
        drain(&self.trace, batch, Sample::Trace)?;
        drain(&self.encoder, batch, Sample::Encoder)?;
        drain(&self.setpoint, batch, Sample::Setpoint)?;
        drain(&self.status, batch, |s| Sample::Status(Box::new(s)))?;
        self.command.poll(node, axis, batch)?;
        self.gains.poll(node, axis, batch);
        Ok(())
    }
}

/// The command blackboard: it holds only the newest command, so a command is recorded when
/// the one there differs from the last one recorded.
struct CommandWatch {
    reader: Option<CommandReader>,
    /// Cycle and timestamp of the last command recorded.
    last: Option<(u64, u64)>,
    last_try: Instant,
}

impl CommandWatch {
    fn poll(
        &mut self,
        node: &Node<ipc::Service>,
        axis: &str,
        batch: &mut Batch,
    ) -> Result<(), String> {
        match &self.reader {
            Some(reader) => {
                let c = reader.read();
                let key = (c.cycle, c.timestamp_ns);
                if c.cycle != u64::MAX && self.last != Some(key) {
                    self.last = Some(key);
                    batch.push((Sample::Command(c), servo_rt::now_ns()));
                }
            }
            // The daemon creates the command channel: look for it now and then.
            None if self.last_try.elapsed() >= Duration::from_millis(100) => {
                self.last_try = Instant::now();
                self.reader = AxisPorts::new(node, axis)
                    .command()
                    .reader()
                    .map_err(|e| e.to_string())?;
            }
            None => {}
        }
        Ok(())
    }
}

/// Asks the daemon for the gains in force whenever their version (in the trace or the
/// status) differs from the last answer, and puts the answers into the batch. The gains
/// service is request-response, so the tuner's own requests cannot be overheard; this
/// records the values behind every version the loop ran with.
#[derive(Default)]
struct GainsWatch {
    client: Option<GainsClient>,
    pending: Option<(GainsPending, Instant)>,
    last_try: Option<Instant>,
    /// The newest version seen in the streams.
    seen: Option<u64>,
    /// The version of the last answer.
    answered: Option<u64>,
}

type GainsClient = iceoryx2::port::client::Client<
    ipc::Service,
    ipc_types::GainsRequest,
    (),
    ipc_types::GainsReply,
    (),
>;
type GainsPending = iceoryx2::pending_response::PendingResponse<
    ipc::Service,
    ipc_types::GainsRequest,
    (),
    ipc_types::GainsReply,
    (),
>;

impl GainsWatch {
    fn poll(&mut self, node: &Node<ipc::Service>, axis: &str, batch: &mut Batch) {
        for (s, _) in batch.iter() {
            match s {
                Sample::Trace(t) => self.seen = Some(t.gains_version),
                Sample::Status(st) => self.seen = Some(st.gains_version),
                _ => {}
            }
        }
        if let Some((pending, sent)) = &self.pending {
            match pending.receive() {
                Ok(Some(r)) => {
                    let reply = *r.payload();
                    self.answered = Some(reply.version);
                    batch.push((Sample::Gains(Box::new(reply)), servo_rt::now_ns()));
                    self.pending = None;
                }
                // A daemon that went away does not answer: ask again later.
                Ok(None) if sent.elapsed() < Duration::from_secs(1) => {}
                _ => {
                    self.pending = None;
                    self.client = None;
                }
            }
            return;
        }
        if self.seen.is_none() || self.seen == self.answered {
            return;
        }
        if self.client.is_none() {
            if self
                .last_try
                .is_some_and(|t| t.elapsed() < Duration::from_millis(100))
            {
                return;
            }
            self.last_try = Some(Instant::now());
            // No gains service (no daemon yet, or one without it): try again later.
            self.client = AxisPorts::new(node, axis).gains().client().ok();
        }
        if let Some(c) = &self.client {
            match c.send_copy(ipc_types::GainsRequest::get()) {
                Ok(p) => self.pending = Some((p, Instant::now())),
                Err(_) => self.client = None,
            }
        }
    }
}

fn drain<T: std::fmt::Debug + Copy + ZeroCopySend>(
    sub: &Subscriber<ipc::Service, T, ()>,
    batch: &mut Batch,
    wrap: fn(T) -> Sample,
) -> Result<(), String> {
    loop {
        match sub.receive() {
            Ok(Some(s)) => batch.push((wrap(*s.payload()), servo_rt::now_ns())),
            Ok(None) => return Ok(()),
            Err(e) => return Err(format!("receive failed: {e:?}")),
        }
    }
}

/// Writes every batch until the receive loop hangs up, then closes the file. On a failed
/// write the file is salvaged and the error says what became of it.
fn write_loop(
    mut writer: RecordingWriter,
    rx: &crossbeam_channel::Receiver<Batch>,
) -> Result<Totals, String> {
    let mut daemon_seen = false;
    let mut write_all = || -> Result<(), String> {
        for batch in rx {
            writer.note_backlog(rx.len());
            for (sample, recv_ns) in &batch {
                if let (Sample::Status(s), false) = (sample, daemon_seen) {
                    daemon_seen = true;
                    writer.add_metadata(daemon_metadata(s))?;
                }
                writer.push(sample, *recv_ns)?;
            }
            writer.maybe_rotate()?;
        }
        Ok(())
    };
    match write_all() {
        Ok(()) => writer.finish(),
        Err(e) => Err(writer.abandon(e)),
    }
}
