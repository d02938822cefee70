//! The recorder against the real stack: a 60 s realtime recording that the Python `mcap`
//! package reads back sample for sample; kill -9, recover and info on cut-off files;
//! rotation and a lockstep replay that reproduces the recorded trace exactly; clear errors
//! on garbage input.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use ipc_types::TraceSample;
use servo_tests::*;

/// SIGTERM to the recorder: it must close its file and exit 0.
fn stop_recorder(mut rec: Proc) {
    assert_eq!(
        rec.terminate(Duration::from_secs(20)),
        Some(0),
        "{}",
        rec.log_text()
    );
}

/// The 120-byte `#[repr(C)]` layout of a trace sample, little-endian (what the Python reader
/// packs), so samples compare bit for bit, NaN included.
fn pack(t: &TraceSample) -> Vec<u8> {
    let mut v = Vec::with_capacity(120);
    v.extend(t.cycle.to_le_bytes());
    v.extend(t.timestamp_ns.to_le_bytes());
    for x in [
        t.r_m, t.v_mps, t.a_mps2, t.y_m, t.e_m, t.sliding, t.u_ff_n, t.u_fb_n, t.u_sw_n, t.u_n,
    ] {
        v.extend(x.to_le_bytes());
    }
    v.extend(t.gains_version.to_le_bytes());
    v.extend(t.profile_start_cycle.to_le_bytes());
    v.extend(t.state.to_le_bytes());
    v.extend(t.flags.to_le_bytes());
    v
}

/// Forward jumps of the cycle number in what the daemon published, as (count, cycles
/// missing): the gaps a faithful recording reports.
fn source_gaps(samples: &[TraceSample]) -> (u64, u64) {
    samples
        .windows(2)
        .filter(|w| w[1].cycle > w[0].cycle + 1)
        .fold((0, 0), |(n, m), w| (n + 1, m + w[1].cycle - w[0].cycle - 1))
}

/// The gaps `info` reports for `stream`, as (count, cycles missing).
fn reported_gaps(info: &serde_json::Value, stream: &str) -> (u64, u64) {
    let g = &info["gaps"][stream];
    (g[0].as_u64().unwrap_or(0), g[1].as_u64().unwrap_or(0))
}

/// Asserts that `got` holds exactly `want`, bit for bit, naming the first sample that differs.
fn assert_same_trace(got: &[u8], want: &[TraceSample], what: &str) {
    assert_eq!(got.len(), want.len() * 120, "{what}: sample count");
    if let Some(i) = (0..want.len()).find(|&i| got[i * 120..(i + 1) * 120] != pack(&want[i])) {
        panic!(
            "{what}: sample {i} differs: sent {:?}, got bytes {:?}",
            want[i],
            &got[i * 120..(i + 1) * 120]
        );
    }
}

fn packed(samples: &[TraceSample]) -> Vec<u8> {
    samples.iter().flat_map(pack).collect()
}

#[test]
fn realtime_60s_recording_has_no_gaps_and_python_mcap_reads_every_trace_sample_exactly() {
    let _rt = realtime_turn();
    let axis = axis("rec-60s");
    let dir = scratch(&axis);
    let file = dir.join("run.mcap");
    // The test's own subscriber sees what the daemon published, independently of the recorder.
    let live = record_trace(&axis);
    let dcfg = write(&dir, "servo.toml", &ismc_daemon_config(&axis, RT, 250));
    let rec = start_recorder(
        &axis,
        &dir,
        &file,
        &["--daemon-config", dcfg.to_str().unwrap()],
    );
    let stack = wafer_stack(&axis, RT, false);
    let plant_log = stack.dir.join("plant.log");
    let t0 = Instant::now();
    let mut to = 0.2;
    while t0.elapsed() < Duration::from_secs(60) {
        // What is recorded is checked, not the loop: should a stall of this shared VM fault
        // it, reset and go on.
        if !tuner(&axis, &["move", "--to", &to.to_string()]).0 {
            tuner(&axis, &["reset"]);
            tuner(&axis, &["enable"]);
        }
        to = 0.2 - to;
        std::thread::sleep(Duration::from_millis(2500));
    }
    stack.stop(&axis);
    std::thread::sleep(Duration::from_millis(300));
    stop_recorder(rec);
    let live = live.finish();
    assert!(
        live.len() > 55 * 5000,
        "the daemon published {} trace samples in 60 s",
        live.len()
    );

    let info = info_json(&file, &[]);
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["summary"], true, "{info}");
    // Every sample the daemon published is in the file, so the gaps the file reports are
    // exactly those of the daemon's own stream (none when the plant keeps up).
    let gaps = source_gaps(&live);
    eprintln!(
        "gaps in the published trace: {gaps:?}; reported: {}",
        info["gaps"]
    );
    assert_eq!(
        reported_gaps(&info, "trace"),
        gaps,
        "{}",
        info["gap_events"]
    );
    // The plant owns the clock: a sync instant it woke too late to publish is a gap of its
    // stream by design, and it counts them; the recording has every other sample.
    let unpublished = plant_unpublished(&std::fs::read_to_string(&plant_log).unwrap());
    assert_eq!(
        reported_gaps(&info, "encoder").1,
        unpublished,
        "{}",
        info["gap_events"]
    );
    assert_eq!(channel_count(&info, "trace"), live.len() as u64);
    assert!(channel_count(&info, "encoder") as f64 > 0.9 * live.len() as f64);
    assert!(channel_count(&info, "status") > 500);
    assert_eq!(info["metadata"]["recorder"]["axis"], axis.as_str());
    assert_eq!(info["metadata"]["daemon"]["law"], "ismc-smc");
    assert_eq!(info["metadata"]["daemon"]["clock"], "plant");
    assert!(
        info["metadata"]["daemon.config"]["toml"]
            .as_str()
            .unwrap()
            .contains("kappa = 40.0")
    );
    let states = info["state_changes"].as_array().unwrap();
    assert_eq!(states[0]["to"], "enabled", "{info}");

    // A reader written by others: the Python mcap package.
    let bin = dir.join("trace.bin");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/read_trace.py");
    let out = Command::new(mcap_python())
        .args([
            script.to_str().unwrap(),
            file.to_str().unwrap(),
            bin.to_str().unwrap(),
        ])
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("the Python reader's JSON");
    eprintln!(
        "60 s at 5 kHz: daemon published {} trace samples; recorded {py}",
        live.len()
    );
    assert_eq!(py["trace"], live.len() as u64);
    assert_eq!(py["encodings"], serde_json::json!(["jsonschema/json"]));
    assert_eq!(py["statistics_message_count"], info["messages"]);
    let decoded = std::fs::read(&bin).expect("trace.bin");
    assert_same_trace(&decoded, &live, "decoded by Python");
}

#[test]
fn kill9_mid_run_leaves_a_file_that_info_reads_in_part_and_recover_makes_valid() {
    let _rt = realtime_turn();
    let axis = axis("rec-kill9");
    let dir = scratch(&axis);
    let file = dir.join("cut.mcap");
    let mut rec = start_recorder(&axis, &dir, &file, &[]);
    let stack = wafer_stack(&axis, "", true);
    // The loop's state does not matter here, only that the streams flow.
    tuner(&axis, &["move", "--to", "0.2"]);
    // A few complete chunks, then the crash.
    let t0 = Instant::now();
    while std::fs::metadata(&file).map_or(0, |m| m.len()) < 1 << 20 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the recording does not grow"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    rec.kill9();
    stack.stop(&axis);

    let (code, out, err) = exec("recorder", &["info", file.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("TRUNCATED"), "{out}");
    assert!(err.contains("recover"), "{err}");
    let cut = info_json(&file, &[]);
    assert_eq!(cut["complete"], false);
    assert!(cut["chunks"].as_u64().unwrap() >= 2, "{cut}");
    let cut_trace = channel_count(&cut, "trace");
    assert!(cut_trace > 1000, "{cut}");

    let fixed = dir.join("fixed.mcap");
    let (code, out, err) = exec(
        "recorder",
        &["recover", file.to_str().unwrap(), fixed.to_str().unwrap()],
    );
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("lost"), "{out}");
    let info = info_json(&fixed, &[]);
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["summary"], true, "{info}");
    assert_eq!(info["chunks"], cut["chunks"]);
    // Every message of every complete chunk, and the metadata.
    assert_eq!(info["messages"], cut["messages"]);
    assert_eq!(channel_count(&info, "trace"), cut_trace);
    assert_eq!(info["metadata"]["recorder"]["axis"], axis.as_str());
    assert_eq!(info["gaps"], cut["gaps"], "{info}");

    // The cut file cut again anywhere, and a damaged chunk: a partial summary or a clear
    // error, never a crash.
    let bytes = std::fs::read(&file).unwrap();
    let mut cases = Vec::new();
    // Damage inside a chunk and in its header: the reader allocates what a record claims.
    for at in [bytes.len() / 4, bytes.len() / 2, 3 * bytes.len() / 4] {
        let mut damaged = bytes.clone();
        for b in &mut damaged[at..at + 64] {
            *b ^= 0x5a;
        }
        cases.push((format!("damaged at {at}"), damaged));
    }
    for n in [9, 17, 100, 4096, bytes.len() / 3, bytes.len() - 1] {
        cases.push((format!("first {n} bytes"), bytes[..n].to_vec()));
    }
    for (what, data) in cases {
        let p = dir.join("case.mcap");
        std::fs::write(&p, &data).unwrap();
        let p = p.to_str().unwrap();
        let out_file = dir.join("case-out.mcap");
        // A cut-off file is shown as far as it goes; a damaged chunk is refused in one line
        // unless skipped (tests/tests/recording_damage.rs checks which chunk it names).
        for args in [vec!["info", p], vec!["info", p, "--json"]] {
            let (code, _, err) = exec("recorder", &args);
            let refused =
                code == Some(1) && err.trim().lines().count() == 1 && err.contains("damaged (");
            assert!(
                code == Some(0) || (what.starts_with("damaged") && refused),
                "{what}: recorder {args:?}: {err}"
            );
            assert!(!err.contains("panicked"), "{what}: {err}");
        }
        for args in [
            vec!["info", p, "--json", "--skip-damaged"],
            vec!["recover", p, out_file.to_str().unwrap()],
        ] {
            let (code, _, err) = exec("recorder", &args);
            assert_eq!(code, Some(0), "{what}: recorder {args:?}: {err}");
            assert!(!err.contains("panicked"), "{what}: {err}");
        }
        assert_eq!(info_json(&out_file, &[])["complete"], true, "{what}");
    }
}

#[test]
fn rotated_realtime_recording_replays_in_lockstep_to_exactly_the_recorded_trace() {
    let _rt = realtime_turn();
    let axis = axis("rec-rot");
    let dir = scratch(&axis);
    let file = dir.join("rot.mcap");
    let live = record_trace(&axis);
    let rec = start_recorder(&axis, &dir, &file, &["--max-size", "1M"]);
    let stack = wafer_stack(&axis, RT, false);
    let plant_log = stack.dir.join("plant.log");
    command_ok(&axis, &["move", "--to", "0.2"]);
    std::thread::sleep(Duration::from_secs(2));
    command_ok(&axis, &["gains", "set", "--kappa", "50", "--eps", "0.025"]);
    std::thread::sleep(Duration::from_secs(2));
    stack.stop(&axis);
    std::thread::sleep(Duration::from_millis(300));
    stop_recorder(rec);
    let live = live.finish();
    assert!(live.len() > 15_000, "{} trace samples", live.len());

    // The parts: rot-000.mcap, rot-001.mcap, ..., each closed properly, gap-free across
    // the boundaries, and together exactly the published trace.
    let parts: Vec<PathBuf> = (0..)
        .map(|i| dir.join(format!("rot-{i:03}.mcap")))
        .take_while(|p| p.exists())
        .collect();
    assert!(parts.len() >= 2, "{parts:?}");
    let mut total = 0;
    let mut gaps = (0, 0);
    let mut encoder_missing = 0;
    for p in &parts {
        let info = info_json(p, &[]);
        assert_eq!(info["complete"], true, "{}", p.display());
        encoder_missing += reported_gaps(&info, "encoder").1;
        assert_eq!(info["metadata"]["daemon"]["clock"], "plant");
        let g = reported_gaps(&info, "trace");
        gaps = (gaps.0 + g.0, gaps.1 + g.1);
        total += channel_count(&info, "trace");
    }
    // Gaps of the encoder stream: only the sync instants the plant could not publish.
    assert_eq!(
        encoder_missing,
        plant_unpublished(&std::fs::read_to_string(&plant_log).unwrap())
    );
    assert_eq!(total, live.len() as u64);
    assert_eq!(gaps, source_gaps(&live));
    // The gains change: an event where the trace's version changed, and the values the
    // daemon reported for both versions.
    let infos: Vec<serde_json::Value> = parts.iter().map(|p| info_json(p, &[])).collect();
    let changes: Vec<&serde_json::Value> = infos
        .iter()
        .flat_map(|i| i["gains_changes"].as_array().unwrap())
        .collect();
    assert_eq!(changes.len(), 1, "{changes:?}");
    assert_eq!(changes[0]["to_version"], 1);
    // Every file after the change says which gains its trace ran with.
    let last = &infos[infos.len() - 1]["gains"];
    assert_eq!(last[0]["version"], 1, "{last}");
    let gains: Vec<&serde_json::Value> = infos
        .iter()
        .flat_map(|i| i["gains"].as_array().unwrap())
        .collect();
    assert!(
        gains
            .iter()
            .any(|g| g["version"] == 0 && g["kappa"] == 40.0),
        "{gains:?}"
    );
    assert!(
        gains
            .iter()
            .any(|g| g["version"] == 1 && g["kappa"] == 50.0 && g["eps"] == 0.025),
        "{gains:?}"
    );

    // Replayed part after part onto another axis, in lockstep: the same samples, bit for bit.
    let other = servo_tests::axis("rec-rot-replay");
    let replayed = record_trace(&other);
    for p in &parts {
        let (code, out, err) = exec(
            "recorder",
            &[
                "--axis",
                &other,
                "replay",
                p.to_str().unwrap(),
                "--lockstep",
            ],
        );
        assert_eq!(code, Some(0), "{err}");
        assert!(out.contains(&format!("replayed on axis {other}")), "{out}");
    }
    let replayed = replayed.finish();
    assert_same_trace(&packed(&replayed), &live, "replayed");
}

#[test]
fn garbage_input_gets_a_one_line_error_and_a_non_zero_exit() {
    let axis = axis("rec-garbage");
    let dir = scratch(&axis);
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty", Vec::new()),
        ("text", b"hello, this is not a recording\n".to_vec()),
        ("noise", noise()),
    ];
    let missing = dir.join("does-not-exist.mcap");
    let mut paths = vec![missing.clone()];
    for (name, data) in &cases {
        paths.push(write_bytes(&dir, name, data));
    }
    for p in &paths {
        let p = p.to_str().unwrap();
        let out = dir.join("out.mcap");
        for args in [
            vec!["info", p],
            vec!["info", p, "--json"],
            vec!["--axis", &axis, "replay", p, "--lockstep"],
            vec!["recover", p, out.to_str().unwrap()],
        ] {
            let (code, _, err) = exec("recorder", &args);
            assert_eq!(code, Some(1), "recorder {args:?}: {err}");
            assert_eq!(err.trim().lines().count(), 1, "recorder {args:?}: {err}");
            assert!(err.starts_with("recorder: "), "{err}");
        }
    }
    // MCAP magic and then garbage: tests/tests/recording_damage.rs.
    let (code, _, err) = exec(
        "recorder",
        &[
            "--axis",
            &axis,
            "record",
            "--out",
            "x.mcap",
            "--max-size",
            "lots",
        ],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("expected a positive number of bytes"), "{err}");
}

fn write_bytes(dir: &Path, name: &str, data: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, data).unwrap();
    p
}
