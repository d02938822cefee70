//! recorder: records every stream of a servo axis to MCAP, and shows, replays and recovers
//! recordings.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};
use recorder::{info, record, recover, replay, writer};

/// Records a servo axis to MCAP; shows, replays and recovers recordings.
#[derive(Debug, Parser)]
#[command(version)]
struct Cli {
    /// The axis (record: required; replay: publish under this axis instead of the recorded one).
    #[arg(long, global = true)]
    axis: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record every stream of the axis until SIGINT/SIGTERM.
    Record {
        /// The output file (with rotation: FILE-000.mcap, FILE-001.mcap, ...).
        #[arg(long)]
        out: PathBuf,
        /// Start a new file after this size (bytes, or with K, M, G).
        #[arg(long, value_parser = parse_size)]
        max_size: Option<u64>,
        /// Start a new file after this long (seconds, or with s, m, h).
        #[arg(long, value_parser = parse_duration)]
        max_duration: Option<Duration>,
        /// The daemon's config file, to store in the recording's metadata.
        #[arg(long)]
        daemon_config: Option<PathBuf>,
    },
    /// Show a recording's channels, counts, time range, gaps, gains changes and faults.
    Info {
        /// The recording.
        file: PathBuf,
        /// As one JSON object.
        #[arg(long)]
        json: bool,
        /// Show a recording with damaged chunks without them (else it is an error).
        #[arg(long)]
        skip_damaged: bool,
    },
    /// Publish a recording on the services of its axis (or of --axis) again.
    Replay {
        /// The recording.
        file: PathBuf,
        /// Times real time.
        #[arg(long, default_value_t = 1.0, conflicts_with = "lockstep")]
        speed: f64,
        /// Ignore the recorded times: recorded order, as fast as subscribers keep up.
        #[arg(long)]
        lockstep: bool,
        /// Replay a recording with damaged chunks without them (else it is refused).
        #[arg(long)]
        skip_damaged: bool,
    },
    /// Copy every intact chunk of a cut-off or damaged recording into a valid file.
    Recover {
        /// The damaged recording.
        input: PathBuf,
        /// The new file.
        output: PathBuf,
    },
}

/// `1000`, `64K`, `100M`, `2G` (powers of 1024).
fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (num, mult) = match t.chars().last().map(|c| c.to_ascii_uppercase()) {
        Some('K') => (&t[..t.len() - 1], 1u64 << 10),
        Some('M') => (&t[..t.len() - 1], 1 << 20),
        Some('G') => (&t[..t.len() - 1], 1 << 30),
        _ => (t, 1),
    };
    match num.trim().parse::<u64>() {
        Ok(n) if n > 0 => n
            .checked_mul(mult)
            .ok_or_else(|| format!("size {s:?} is too large")),
        _ => Err(format!(
            "size {s:?}: expected a positive number of bytes, optionally with K, M or G"
        )),
    }
}

/// `30`, `30s`, `5m`, `1h`, `0.5s`.
fn parse_duration(s: &str) -> Result<Duration, String> {
    let t = s.trim();
    let (num, mult) = match t.chars().last() {
        Some('s') => (&t[..t.len() - 1], 1.0),
        Some('m') => (&t[..t.len() - 1], 60.0),
        Some('h') => (&t[..t.len() - 1], 3600.0),
        _ => (t, 1.0),
    };
    match num.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x * mult < 1e9 => {
            Ok(Duration::from_secs_f64(x * mult))
        }
        _ => Err(format!(
            "duration {s:?}: expected a positive number of seconds, optionally with s, m or h"
        )),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("recorder: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), String> {
    if let Some(a) = &cli.axis {
        ipc_types::validate_axis(a).map_err(|e| format!("--axis: {e}"))?;
    }
    match cli.command {
        Command::Record {
            out,
            max_size,
            max_duration,
            daemon_config,
        } => {
            let axis = cli.axis.ok_or("record needs --axis")?;
            let cfg = record::RecordConfig {
                axis,
                out,
                rotation: writer::Rotation {
                    max_bytes: max_size,
                    max_duration,
                },
                daemon_config,
            };
            run_record(&cfg)
        }
        Command::Info {
            file,
            json,
            skip_damaged,
        } => run_info(&file, json, skip_damaged),
        Command::Replay {
            file,
            speed,
            lockstep,
            skip_damaged,
        } => {
            if !(speed.is_finite() && speed > 0.0) {
                return Err(format!("--speed {speed}: must be a positive number"));
            }
            let cfg = replay::ReplayConfig {
                file,
                axis: cli.axis,
                pace: if lockstep {
                    replay::Pace::Lockstep
                } else {
                    replay::Pace::Speed(speed)
                },
                skip_damaged,
            };
            run_replay(&cfg)
        }
        Command::Recover { input, output } => run_recover(&input, &output),
    }
}

fn run_record(cfg: &record::RecordConfig) -> Result<(), String> {
    let stop = servo_rt::signals::install();
    let totals = record::record(cfg, stop)?;
    println!("{}", summary_line(&totals));
    Ok(())
}

fn run_info(file: &Path, json: bool, skip_damaged: bool) -> Result<(), String> {
    let fi = info::info(file)?;
    if !fi.damaged.is_empty() && !skip_damaged {
        return Err(format!(
            "{}: {}; `--skip-damaged` shows the rest, `recorder recover` saves every intact chunk",
            file.display(),
            recorder::read::Damaged(fi.damaged)
        ));
    }
    if json {
        println!("{}", serde_json::to_string(&fi).map_err(|e| e.to_string())?);
    } else {
        print!("{}", info::render(&fi));
    }
    for d in &fi.damaged {
        eprintln!("recorder: {}: skipped: {d}", file.display());
    }
    if let Some(t) = &fi.truncated {
        eprintln!(
            "recorder: {} is cut off at byte {} ({}); shown is the readable part; `recorder recover` saves it",
            file.display(),
            t.offset,
            t.reason
        );
    }
    Ok(())
}

fn run_replay(cfg: &replay::ReplayConfig) -> Result<(), String> {
    let stop = servo_rt::signals::install();
    let r = replay::replay(cfg, stop)?;
    let counts: Vec<String> = r
        .published
        .iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect();
    println!("replayed on axis {}: {}", r.axis, counts.join(", "));
    for d in &r.skipped {
        eprintln!("recorder: skipped: {d}");
    }
    if let Some(t) = r.truncated {
        eprintln!("recorder: the recording is cut off, replayed up to the cut: {t}");
    }
    if r.interrupted {
        eprintln!("recorder: replay interrupted");
    }
    Ok(())
}

fn run_recover(input: &Path, output: &Path) -> Result<(), String> {
    let r = recover::recover(input, output)?;
    for d in &r.dropped {
        eprintln!("recorder: {}: dropped: {d}", input.display());
    }
    if r.input_complete && r.dropped.is_empty() {
        println!(
            "{} was complete: copied {} messages, {} metadata records to {}; nothing lost",
            input.display(),
            r.messages,
            r.metadata,
            output.display()
        );
    } else {
        println!(
            "recovered {} messages from {} intact chunks and {} metadata records into {}; lost: {}; last recovered log time {} ns",
            r.messages,
            r.chunks,
            r.metadata,
            output.display(),
            lost_parts(&r, input),
            r.last_log_time_ns.map_or("none".into(), |t| t.to_string()),
        );
    }
    Ok(())
}

/// What a recovery could not save, for its summary line.
fn lost_parts(r: &recover::Recovery, input: &Path) -> String {
    let mut lost = Vec::new();
    if !r.dropped.is_empty() {
        lost.push(format!("{} damaged parts (listed above)", r.dropped.len()));
    }
    if let Some(reason) = &r.reason {
        lost.push(format!(
            "the last {} bytes of {} ({reason}), and whatever the recorder had not yet written out (at most one chunk, {} KiB of messages)",
            r.lost_bytes,
            input.display(),
            writer::CHUNK_BYTES / 1024,
        ));
    }
    lost.join("; ")
}

fn summary_line(t: &writer::Totals) -> String {
    let files: Vec<String> = t.files.iter().map(|f| f.display().to_string()).collect();
    let counts: Vec<String> = t
        .streams
        .iter()
        .map(|(k, c)| format!("{k} {}", c.messages))
        .collect();
    let gaps: Vec<String> = t
        .streams
        .iter()
        .filter(|(_, c)| c.gaps > 0)
        .map(|(k, c)| format!("{k} {} ({} missing)", c.gaps, c.missing))
        .collect();
    format!(
        "recorded {}: {}; gaps: {}{}",
        files.join(", "),
        counts.join(", "),
        if gaps.is_empty() {
            "none".into()
        } else {
            gaps.join(", ")
        },
        if t.streams.get("command").is_some_and(|c| c.gaps > 0) {
            " (command is sampled from a blackboard: missed updates lose nothing, the trace carries every command)"
        } else {
            ""
        }
    )
}
