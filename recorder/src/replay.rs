//! `recorder replay`: publishes a recording's streams again on the services of an axis (the
//! recorded one, or another), so the tuner and every other tool see the recorded run as if
//! it were live. Every sample goes out exactly as it was recorded, timestamps included.
//!
//! Pacing: `--speed X` follows the recorded log times X times faster than real time.
//! `--lockstep` ignores them and publishes in recorded order as fast as subscribers can take
//! it: in bursts of [`LOCKSTEP_BURST`] samples, one burst per millisecond, so a subscriber
//! with the trace buffer (8192) that polls at least every few milliseconds never overflows
//! and receives the recorded stream sample for sample.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use ipc_types::AxisPorts;
use ipc_types::services::{self, CommandWriter};
use mcap::records::MessageHeader;

use crate::codec::{Sample, Stream};
use crate::read::{ChannelInfo, Damage, End, Item};

/// Samples per millisecond in lockstep (1 M samples/s at most).
pub const LOCKSTEP_BURST: u64 = 1024;

/// How long the publishers stay up after the last sample, so subscribers can take what is
/// still in their buffers.
const LINGER: Duration = Duration::from_millis(500);

/// How the replay is paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Follow the recorded log times, this many times faster than real time.
    Speed(f64),
    /// Recorded order, no timing, bursts a polling subscriber keeps up with.
    Lockstep,
}

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// The recording.
    pub file: PathBuf,
    /// Publish under this axis instead of the recorded one.
    pub axis: Option<String>,
    /// Pacing.
    pub pace: Pace,
    /// Replay a recording with damaged chunks, without them (else it is refused before
    /// anything is published).
    pub skip_damaged: bool,
}

/// What a replay published.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplayReport {
    /// The axis it published on.
    pub axis: String,
    /// Samples per stream name.
    pub published: BTreeMap<&'static str, u64>,
    /// The file was cut off; this is how far it went.
    pub truncated: Option<String>,
    /// Damaged chunks skipped.
    pub skipped: Vec<Damage>,
    /// Stopped by a signal.
    pub interrupted: bool,
}

#[derive(Default)]
struct Ports {
    trace: Option<Publisher<ipc::Service, ipc_types::TraceSample, ()>>,
    encoder: Option<Publisher<ipc::Service, ipc_types::EncoderSample, ()>>,
    setpoint: Option<Publisher<ipc::Service, ipc_types::SetpointSample, ()>>,
    status: Option<Publisher<ipc::Service, ipc_types::StatusSample, ()>>,
    command: Option<CommandWriter>,
}

fn send<T: std::fmt::Debug + Copy + ZeroCopySend>(
    p: &Publisher<ipc::Service, T, ()>,
    v: T,
) -> Result<(), String> {
    p.send_copy(v)
        .map(|_| ())
        .map_err(|e| format!("publish failed: {e:?}"))
}

impl Ports {
    fn publish(&mut self, node: &Node<ipc::Service>, axis: &str, s: Sample) -> Result<(), String> {
        let e = |e: ipc_types::IpcError| e.to_string();
        match s {
            Sample::Trace(v) => {
                if self.trace.is_none() {
                    self.trace = Some(AxisPorts::new(node, axis).trace().publisher().map_err(e)?);
                }
                self.trace.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Encoder(v) => {
                if self.encoder.is_none() {
                    self.encoder = Some(
                        AxisPorts::new(node, axis)
                            .encoder()
                            .publisher()
                            .map_err(e)?,
                    );
                }
                self.encoder.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Setpoint(v) => {
                if self.setpoint.is_none() {
                    self.setpoint = Some(
                        AxisPorts::new(node, axis)
                            .setpoint()
                            .publisher()
                            .map_err(e)?,
                    );
                }
                self.setpoint.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Status(v) => {
                if self.status.is_none() {
                    self.status = Some(AxisPorts::new(node, axis).status().publisher().map_err(e)?);
                }
                self.status.as_ref().map_or(Ok(()), |x| send(x, *v))
            }
            // Not replayed (filtered out by the caller).
            Sample::Gains(_) => Ok(()),
            Sample::Command(v) => {
                if self.command.is_none() {
                    self.command = Some(AxisPorts::new(node, axis).command().writer().map_err(e)?);
                }
                if let Some(c) = &self.command {
                    c.write(v);
                }
                Ok(())
            }
        }
    }
}

/// Replays `cfg.file` until its end or until `stop` is set.
pub fn replay(cfg: &ReplayConfig, stop: &AtomicBool) -> Result<ReplayReport, String> {
    let shown = cfg.file.display().to_string();
    let buf = crate::read::load(&cfg.file)?;
    let recording = crate::read::open(&buf).map_err(|e| format!("{shown}: {e}"))?;
    // A replay cannot take back what it published: find any damage before publishing.
    if !cfg.skip_damaged {
        if let Err(d) = recording.scan(|_| true).intact() {
            return Err(format!(
                "{shown}: {d}; `--skip-damaged` replays the rest, `recorder recover` saves every intact chunk"
            ));
        }
    }
    let bar = progress_bar(&buf);
    let mut replayer = Replayer {
        axis: cfg.axis.as_deref(),
        recorded_axis: None,
        ports: Ports::default(),
        node: None,
        pacer: Pacer {
            pace: cfg.pace,
            clock: None,
            newest: 0,
            sent: 0,
        },
        report: ReplayReport::default(),
    };
    let mut failure: Option<String> = None;
    let scanned = recording.scan(|item| {
        if let Err(e) = replayer.item(item, &bar) {
            failure = Some(e);
            return false;
        }
        !stop.load(Ordering::Relaxed)
    });
    bar.finish_and_clear();
    if let Some(f) = failure {
        return Err(format!("{shown}: {f}"));
    }
    let mut report = replayer.report;
    report.interrupted = stop.load(Ordering::Relaxed);
    if let End::CutOff { at, reason } = scanned.end {
        report.truncated = Some(format!("stopped at byte {at}: {reason}"));
    }
    report.skipped = scanned.damage;
    match replayer.node {
        Some((_, axis)) => report.axis = axis,
        None => {
            return Err(format!(
                "{shown}: holds no servo stream to replay (no trace, encoder, command, setpoint or status messages)"
            ));
        }
    }
    std::thread::sleep(LINGER);
    Ok(report)
}

/// A bar over the recording's messages, if its summary counts them, else a spinner.
fn progress_bar(buf: &[u8]) -> indicatif::ProgressBar {
    let total = mcap::Summary::read(buf)
        .ok()
        .flatten()
        .and_then(|s| s.stats.map(|st| st.message_count));
    let bar = match total {
        Some(n) => indicatif::ProgressBar::new(n),
        None => indicatif::ProgressBar::new_spinner(),
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} replay {elapsed_precise} [{wide_bar}] {pos}/{len} messages",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// A replay under way: what it has learnt from the recording so far and where it publishes.
struct Replayer<'a> {
    /// `--axis`: publish under this axis instead of the recorded one.
    axis: Option<&'a str>,
    /// The axis the recording names (in its metadata or its channels).
    recorded_axis: Option<String>,
    // Before `node`: fields drop in order, and the ports go before their node.
    ports: Ports,
    /// The node and the axis published on, from the first sample to publish.
    node: Option<(Node<ipc::Service>, String)>,
    pacer: Pacer,
    report: ReplayReport,
}

impl Replayer<'_> {
    fn item(&mut self, item: Item<'_>, bar: &indicatif::ProgressBar) -> Result<(), String> {
        match item {
            Item::Metadata(m) if m.name == "recorder" => self.note_axis(m.metadata.get("axis")),
            Item::Channel(c) => self.note_axis(c.metadata.get("axis")),
            Item::Message {
                channel,
                header,
                data,
            } => self.message(channel, &header, data, bar)?,
            _ => {}
        }
        Ok(())
    }

    /// The first axis the recording names is the recorded one.
    fn note_axis(&mut self, axis: Option<&String>) {
        if let Some(a) = axis {
            self.recorded_axis.get_or_insert_with(|| a.clone());
        }
    }

    /// Publishes a message of a servo stream when it is due; every message counts on `bar`.
    fn message(
        &mut self,
        channel: &ChannelInfo,
        header: &MessageHeader,
        data: &[u8],
        bar: &indicatif::ProgressBar,
    ) -> Result<(), String> {
        // Events are the recorder's own, gains replies were answers to it:
        // neither is a service to publish on.
        let Some(stream) = channel
            .stream
            .filter(|s| !matches!(s, Stream::Events | Stream::Gains))
        else {
            bar.inc(1);
            return Ok(());
        };
        let sample = Sample::read(stream, data).ok_or_else(|| {
            format!(
                "message {} on {} is not a valid {}",
                header.sequence,
                channel.topic,
                stream.schema_name()
            )
        })?;
        if self.node.is_none() {
            self.node = Some(open_node(self.axis, self.recorded_axis.as_deref())?);
        }
        let Some((n, axis)) = &self.node else {
            return Ok(());
        };
        self.pacer.wait(header.log_time);
        self.ports.publish(n, axis, sample)?;
        self.pacer.sent += 1;
        *self.report.published.entry(stream.name()).or_default() += 1;
        bar.inc(1);
        Ok(())
    }
}

/// The node of the replay, after checking that no live daemon or plant serves the axis (a
/// replay beside them would interleave two runs on the same services).
fn open_node(
    axis: Option<&str>,
    recorded: Option<&str>,
) -> Result<(Node<ipc::Service>, String), String> {
    let axis = axis
        .or(recorded)
        .ok_or("the recording does not name its axis; give one with --axis")?
        .to_string();
    ipc_types::validate_axis(&axis).map_err(|e| format!("axis: {e}"))?;
    for owner in ["servo-daemon", "plant-emulator"] {
        if services::cleanup_and_count_alive(&format!("{owner}.{axis}")) > 0 {
            return Err(format!(
                "axis {axis} has a running {owner}; stop it, or replay onto another axis with --axis"
            ));
        }
    }
    let node = services::node(&format!("recorder-replay.{axis}")).map_err(|e| e.to_string())?;
    Ok((node, axis))
}

/// Holds each sample back until it is due.
struct Pacer {
    pace: Pace,
    /// The first log time paced, and when it went out.
    clock: Option<(u64, Instant)>,
    /// The newest log time so far.
    newest: u64,
    /// Samples published.
    sent: u64,
}

impl Pacer {
    fn wait(&mut self, log_time: u64) {
        match self.pace {
            Pace::Lockstep => {
                if self.sent > 0 && self.sent % LOCKSTEP_BURST == 0 {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            Pace::Speed(speed) => {
                // Messages of different streams interleave slightly out of log-time order (they
                // are stored in order of receipt): never wait for an earlier time.
                self.newest = self.newest.max(log_time);
                let (t0, w0) = *self.clock.get_or_insert((self.newest, Instant::now()));
                let due = w0 + Duration::from_secs_f64((self.newest - t0) as f64 * 1e-9 / speed);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
            }
        }
    }
}
