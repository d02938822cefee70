//! Recorder throughput, beside the raw `mcap` writer in the same run, and the highest stream
//! rate the real `recorder` binary records with zero drops on this machine.
//!
//! 1. The same trace and encoder samples go through the recorder's writer (JSON encoding,
//!    gap tracking, events, zstd chunks) and through a bare `mcap::Writer` with the same
//!    options that is handed the already-encoded JSON: messages per second of each, and the
//!    ratio.
//! 2. A publisher in this process sends trace and encoder samples at R Hz each (in 100 µs
//!    bursts, as the daemon's trace thread does) for 3 s while `target/release/recorder`
//!    records them; R doubles until a recording misses a sample.
//!
//! `cargo build --release -p recorder && cargo bench -p recorder --bench record`

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use ipc_types::{EncoderSample, TraceSample, services};
use recorder::codec::Sample;
use recorder::writer::{RecordingWriter, Rotation, write_options};

fn trace(k: u64) -> TraceSample {
    let t = k as f64 * 2e-4;
    TraceSample {
        cycle: k,
        timestamp_ns: 1_000_000_000 + k * 200_000,
        r_m: 0.1 * (t * 3.0).sin(),
        v_mps: 0.3 * (t * 3.0).cos(),
        a_mps2: -0.9 * (t * 3.0).sin(),
        y_m: 0.1 * (t * 3.0).sin() + 1e-9 * (k as f64 * 0.7).sin(),
        e_m: 1e-9 * (k as f64 * 0.7).sin(),
        sliding: 1e-7 * (t * 5.0).cos(),
        u_ff_n: 12.0 * (t * 3.0).sin(),
        u_fb_n: 3.0 * (t * 7.0).cos(),
        u_sw_n: 40.0 * (t * 11.0).sin().signum(),
        u_n: 55.0 * (t * 3.0).sin(),
        gains_version: 0,
        profile_start_cycle: u64::MAX,
        state: 1,
        flags: 1,
        wake_ns: 0,
        command_delay_ns: 0,
        u_exc_n: 0.0,
    }
}

fn encoder(k: u64) -> EncoderSample {
    EncoderSample {
        cycle: k,
        timestamp_ns: 1_000_000_000 + k * 200_000 - 50_000,
        position_m: 0.1 * (k as f64 * 6e-4).sin(),
        applied_force_n: 55.0 * (k as f64 * 6e-4).sin(),
        flags: 0,
        reserved: 0,
    }
}

fn samples(n: u64) -> Vec<Sample> {
    (0..n)
        .flat_map(|k| [Sample::Encoder(encoder(k)), Sample::Trace(trace(k))])
        .collect()
}

/// Messages per second of the recorder's writer.
fn recorder_rate(s: &[Sample], out: &Path) -> f64 {
    let t0 = Instant::now();
    let mut w = RecordingWriter::create(out, "bench", Rotation::default(), Vec::new()).unwrap();
    for (i, m) in s.iter().enumerate() {
        w.push(m, i as u64).unwrap();
    }
    w.finish().unwrap();
    s.len() as f64 / t0.elapsed().as_secs_f64()
}

/// Messages per second of a bare mcap writer given the encoded messages.
fn raw_rate(s: &[Sample], out: &Path) -> f64 {
    let encoded: Vec<(u16, u64, Vec<u8>)> = s
        .iter()
        .map(|m| {
            let mut v = Vec::new();
            m.write(&mut v);
            let ch = if matches!(m, Sample::Trace(_)) { 1 } else { 2 };
            (ch, m.timestamp_ns(), v)
        })
        .collect();
    let t0 = Instant::now();
    let file = std::fs::File::create(out).unwrap();
    let mut w = write_options().create(file).unwrap();
    let meta = Default::default();
    let schema = w.add_schema("s", "jsonschema", b"{}").unwrap();
    let trace = w.add_channel(schema, "/trace", "json", &meta).unwrap();
    let enc = w.add_channel(schema, "/encoder", "json", &meta).unwrap();
    for (i, (ch, t, data)) in encoded.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: if *ch == 1 { trace } else { enc },
            sequence: i as u32,
            log_time: *t,
            publish_time: i as u64,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
    s.len() as f64 / t0.elapsed().as_secs_f64()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Publishes trace and encoder samples at `rate_hz` each for `secs` while the recorder
/// binary records; returns (published per stream, recorded trace, recorded encoder, gaps).
fn live_run(recorder: &Path, dir: &Path, rate_hz: f64, secs: f64) -> (u64, u64, u64, u64) {
    let axis = format!("bench-{}-{}", std::process::id(), rate_hz as u64);
    let file = dir.join(format!("{axis}.mcap"));
    let node = services::node(&format!("bench.{axis}")).unwrap();
    let tp = ipc_types::AxisPorts::new(&node, &axis)
        .trace()
        .publisher()
        .unwrap();
    let ep = ipc_types::AxisPorts::new(&node, &axis)
        .encoder()
        .publisher()
        .unwrap();
    let log = dir.join(format!("{axis}.log"));
    let mut child = Command::new(recorder)
        .args(["--axis", &axis, "record", "--out", file.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("recording axis")
    {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "recorder did not start"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let start = Instant::now();
    let total = (rate_hz * secs) as u64;
    let mut k = 0;
    while k < total {
        // Everything due by now, as the daemon's trace thread sends its queue every 100 µs.
        let due = ((start.elapsed().as_secs_f64() * rate_hz) as u64).min(total);
        while k < due {
            ep.send_copy(encoder(k)).unwrap();
            tp.send_copy(trace(k)).unwrap();
            k += 1;
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    std::thread::sleep(Duration::from_millis(300));
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
    let info = recorder::info::info(&file).unwrap();
    let count = |s: &str| {
        info.channels
            .iter()
            .find(|c| c.topic.ends_with(s))
            .map_or(0, |c| c.messages)
    };
    let gaps = info.gaps.values().map(|g| g.1).sum();
    let _ = std::fs::remove_file(&file);
    (total, count("/trace"), count("/encoder"), gaps)
}

fn main() {
    let dir = std::env::temp_dir().join(format!("recorder-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let n = 200_000;
    let s = samples(n);
    let out = dir.join("w.mcap");
    let (mut rec, mut raw) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        rec.push(recorder_rate(&s, &out));
        raw.push(raw_rate(&s, &out));
    }
    let (rec, raw) = (median(rec), median(raw));
    println!(
        "writer throughput, {} messages (trace + encoder), median of 5:",
        s.len()
    );
    println!(
        "  raw mcap writer (pre-encoded JSON): {:>10.0} messages/s",
        raw
    );
    println!(
        "  recorder writer (encode + track):   {:>10.0} messages/s",
        rec
    );
    println!("  ratio recorder / raw:               {:>10.2}", rec / raw);

    let exe = std::env::current_exe().unwrap();
    let recorder: PathBuf = exe
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("recorder"))
        .unwrap();
    if !recorder.exists() {
        println!(
            "live: {} is missing; run `cargo build --release -p recorder` first",
            recorder.display()
        );
        return;
    }
    println!("live recording, trace and encoder at R Hz each for 3 s:");
    let mut best = None;
    let mut rate = 5000.0;
    while rate <= 640_000.0 {
        let (sent, trace, enc, gaps) = live_run(&recorder, &dir, rate, 3.0);
        let ok = trace == sent && enc == sent && gaps == 0;
        println!(
            "  R = {:>7.0} Hz: sent {sent} each, recorded trace {trace}, encoder {enc}, missing {gaps}: {}",
            rate,
            if ok { "zero drops" } else { "DROPS" }
        );
        if !ok {
            break;
        }
        best = Some(rate);
        rate *= 2.0;
    }
    match best {
        Some(r) => println!("highest rate with zero drops: {r:.0} Hz per stream"),
        None => println!("drops at every rate tried"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}
