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
use ipc_types::PROTOCOL_VERSION;
use ipc_types::services::{self, CommandWriter};

use crate::codec::{Sample, Stream};
use crate::read::{End, Item, scan};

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
        let p = PROTOCOL_VERSION;
        match s {
            Sample::Trace(v) => {
                if self.trace.is_none() {
                    self.trace = Some(services::trace_publisher(node, axis, p).map_err(e)?);
                }
                self.trace.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Encoder(v) => {
                if self.encoder.is_none() {
                    self.encoder = Some(services::encoder_publisher(node, axis, p).map_err(e)?);
                }
                self.encoder.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Setpoint(v) => {
                if self.setpoint.is_none() {
                    self.setpoint = Some(services::setpoint_publisher(node, axis, p).map_err(e)?);
                }
                self.setpoint.as_ref().map_or(Ok(()), |x| send(x, v))
            }
            Sample::Status(v) => {
                if self.status.is_none() {
                    self.status = Some(services::status_publisher(node, axis, p).map_err(e)?);
                }
                self.status.as_ref().map_or(Ok(()), |x| send(x, *v))
            }
            // Not replayed (filtered out by the caller).
            Sample::Gains(_) => Ok(()),
            Sample::Command(v) => {
                if self.command.is_none() {
                    self.command = Some(services::command_writer(node, axis, p).map_err(e)?);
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
    let total = mcap::Summary::read(&buf)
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

    let mut report = ReplayReport::default();
    let mut recorded_axis: Option<String> = None;
    let mut node: Option<(Node<ipc::Service>, String)> = None;
    let mut ports = Ports::default();
    let mut failure: Option<String> = None;
    let mut clock: Option<(u64, Instant)> = None;
    let mut newest_log = 0u64;
    let mut sent = 0u64;

    let scanned = scan(&buf, |item| {
        let r = (|| -> Result<(), String> {
            match item {
                Item::Metadata(m) if m.name == "recorder" => {
                    if let Some(a) = m.metadata.get("axis") {
                        recorded_axis.get_or_insert_with(|| a.clone());
                    }
                }
                Item::Channel(c) => {
                    if let Some(a) = c.metadata.get("axis") {
                        recorded_axis.get_or_insert_with(|| a.clone());
                    }
                }
                Item::Message {
                    channel,
                    header,
                    data,
                } => {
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
                    if node.is_none() {
                        node = Some(open_node(cfg.axis.as_deref(), recorded_axis.as_deref())?);
                    }
                    let Some((n, axis)) = &node else {
                        return Ok(());
                    };
                    pace(cfg.pace, &mut clock, &mut newest_log, header.log_time, sent);
                    ports.publish(n, axis, sample)?;
                    sent += 1;
                    *report.published.entry(stream.name()).or_default() += 1;
                    bar.inc(1);
                }
                _ => {}
            }
            Ok(())
        })();
        if let Err(e) = r {
            failure = Some(e);
            return false;
        }
        !stop.load(Ordering::Relaxed)
    })
    .map_err(|e| format!("{shown}: {e}"))?;
    bar.finish_and_clear();
    if let Some(f) = failure {
        return Err(format!("{shown}: {f}"));
    }
    report.interrupted = stop.load(Ordering::Relaxed);
    if let End::Truncated { offset, reason } = scanned.end {
        report.truncated = Some(format!("stopped at byte {offset}: {reason}"));
    }
    match node {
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

fn pace(
    pace: Pace,
    clock: &mut Option<(u64, Instant)>,
    newest: &mut u64,
    log_time: u64,
    sent: u64,
) {
    match pace {
        Pace::Lockstep => {
            if sent > 0 && sent % LOCKSTEP_BURST == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        Pace::Speed(speed) => {
            // Messages of different streams interleave slightly out of log-time order (they
            // are stored in order of receipt): never wait for an earlier time.
            *newest = (*newest).max(log_time);
            let (t0, w0) = *clock.get_or_insert((*newest, Instant::now()));
            let due = w0 + Duration::from_secs_f64((*newest - t0) as f64 * 1e-9 / speed);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }
}
