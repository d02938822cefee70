//! Damaged recordings and failed writes, through the real `recorder` and `tuner-client`
//! binaries: a chunk damaged in the middle is named and skipped only when asked, `recover`
//! keeps every intact chunk (as many messages as the Python `mcap` package decodes with the
//! file's chunk index); garbage after the MCAP magic is not a recording; a full disk is
//! named as such and leaves either no file or a valid one.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use servo_tests::*;

/// The one line a refused command printed.
fn one_line(err: &str, prefix: &str) -> String {
    let lines: Vec<&str> = err.trim().lines().collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].starts_with(prefix), "{err}");
    lines[0].to_string()
}

/// The (offset, length) of every chunk record, by walking the records from the magic on
/// (the file's own structure, read without the recorder's reader).
fn chunk_records(buf: &[u8]) -> Vec<(usize, usize)> {
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= buf.len() && buf[at] != 0x0f && buf[at] != 0x02 {
        let len = u64::from_le_bytes(buf[at + 1..at + 9].try_into().unwrap()) as usize;
        if buf[at] == 0x06 {
            out.push((at, 9 + len));
        }
        at += 9 + len;
    }
    out
}

/// The Python `mcap` package's count with the file's chunk index (tests/python).
fn python_count(file: &Path) -> serde_json::Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/count_by_chunk_index.py");
    let out = Command::new(mcap_python())
        .args([script.to_str().unwrap(), file.to_str().unwrap()])
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the Python reader's JSON")
}

#[test]
fn a_chunk_damaged_in_the_middle_is_named_and_skipped_only_when_asked_and_recover_keeps_every_intact_chunk()
 {
    let _rt = realtime_turn();
    let axis = axis("dmg-mid");
    let stack = wafer_stack(&axis, "", true);
    let dir = stack.dir.clone();
    let file = dir.join("session.mcap");
    let servo_toml = dir.join("servo.toml");
    let mut rec = start_recorder(
        &axis,
        &dir,
        &file,
        &["--daemon-config", servo_toml.to_str().unwrap()],
    );
    // A tuning session (for `offline`), then moves until the file has a dozen chunks.
    let (ok, text) = tuner(&axis, &["tune", "--from", "100,0.005", "--iterations", "2"]);
    assert!(ok, "{text}");
    let t0 = Instant::now();
    let mut to = 0.2;
    while chunk_records(&std::fs::read(&file).unwrap()).len() < 12 {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "the recording does not grow"
        );
        tuner(&axis, &["move", "--to", &to.to_string()]);
        to = 0.2 - to;
        std::thread::sleep(Duration::from_millis(300));
    }
    assert_eq!(
        rec.terminate(Duration::from_secs(20)),
        Some(0),
        "{}",
        rec.log_text()
    );
    stack.stop(&axis);

    // 100 bytes overwritten in the middle of chunk 7; footer and summary intact.
    let mut bytes = std::fs::read(&file).unwrap();
    let chunks = chunk_records(&bytes);
    let n = chunks.len();
    let (at, len) = chunks[6];
    let mid = at + len / 2;
    for (i, b) in bytes[mid - 50..mid + 50].iter_mut().enumerate() {
        *b = !*b ^ (i as u8);
    }
    let damaged = dir.join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let d = damaged.to_str().unwrap();
    let py = python_count(&damaged);
    eprintln!("{n} chunks, chunk 7 at byte {at}; Python with the chunk index: {py}");
    assert_eq!(py["chunks"], n as u64);
    assert_eq!(py["failed_chunks"], serde_json::json!([7]));
    let named = format!("chunk 7 of {n} (bytes {at}..{})", at + len);

    // info: refused in one line that names the chunk, unless asked to go on.
    let (code, _, err) = exec("recorder", &["info", d]);
    assert_eq!(code, Some(1), "{err}");
    let line = one_line(&err, "recorder: ");
    assert!(
        line.contains(&named) && line.contains("--skip-damaged"),
        "{line}"
    );
    eprintln!("info: {line}");
    let (code, out, err) = exec("recorder", &["info", d, "--skip-damaged"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains(&format!("damaged:   {named}")), "{out}");
    assert!(err.contains(&format!("skipped: {named}")), "{err}");
    let shown = info_json(&damaged, &["--skip-damaged"]);
    assert_eq!(shown["messages"], py["messages"], "{shown}");
    assert_eq!(shown["chunks"], n as u64 - 1);
    assert_eq!(shown["complete"], true);
    assert_eq!(shown["damaged"][0]["chunks"], serde_json::json!([7]));

    // recover: every intact chunk, as the Python reader decodes them, and says what it dropped.
    let fixed = dir.join("fixed.mcap");
    let (code, out, err) = exec("recorder", &["recover", d, fixed.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains(&format!("dropped: {named}")), "{err}");
    eprintln!("recover: {}{}", err.trim(), out.trim());
    let recovered = info_json(&fixed, &[]);
    assert_eq!(recovered["complete"], true);
    assert_eq!(recovered["summary"], true);
    assert_eq!(recovered["messages"], py["messages"], "{recovered}");
    let py_fixed = python_count(&fixed);
    assert_eq!(py_fixed["failed_chunks"], serde_json::json!([]));
    assert_eq!(py_fixed["messages"], py["messages"]);
    eprintln!(
        "messages: recover {}, Python with the index {}, undamaged file {}",
        recovered["messages"],
        py["messages"],
        info_json(&file, &[])["messages"]
    );

    // replay: refused before anything is published; with --skip-damaged every intact trace
    // sample goes out.
    let other = servo_tests::axis("dmg-mid-replay");
    let live = record_trace(&other);
    let replay = |extra: &[&str]| {
        let mut args = vec!["--axis", other.as_str(), "replay", d, "--lockstep"];
        args.extend_from_slice(extra);
        exec("recorder", &args)
    };
    let (code, _, err) = replay(&[]);
    assert_eq!(code, Some(1), "{err}");
    let line = one_line(&err, "recorder: ");
    assert!(line.contains(&named), "{line}");
    let (code, _, err) = replay(&["--skip-damaged"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains(&format!("skipped: {named}")), "{err}");
    let replayed = live.finish();
    assert_eq!(replayed.len() as u64, channel_count(&shown, "trace"));

    // offline: refused, or with --skip-damaged the same updates as from the recovered file.
    let (code, _, err) = exec("tuner-client", &["offline", d]);
    assert_eq!(code, Some(1), "{err}");
    let line = one_line(&err, "tuner-client: ");
    assert!(
        line.contains(&named) && line.contains("--skip-damaged"),
        "{line}"
    );
    let (code, skipped, err) = exec("tuner-client", &["offline", d, "--skip-damaged", "--json"]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains(&format!("skipped: {named}")), "{err}");
    let (code, from_fixed, err) = exec(
        "tuner-client",
        &["offline", fixed.to_str().unwrap(), "--json"],
    );
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(skipped, from_fixed);
}

#[test]
fn garbage_after_the_mcap_magic_is_not_a_recording_in_one_line_and_recover_writes_nothing() {
    let dir = scratch(&axis("dmg-garbage"));
    let magic = b"\x89MCAP0\r\n".to_vec();
    for (name, data) in [
        ("magic-noise.mcap", [magic.clone(), noise()].concat()),
        (
            "magic-huge-record.mcap",
            [magic.clone(), vec![0x06], u64::MAX.to_le_bytes().to_vec()].concat(),
        ),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, &data).unwrap();
        let p = p.to_str().unwrap();
        let out = dir.join(format!("out-{name}"));
        for args in [
            vec!["info", p],
            vec!["info", p, "--json", "--skip-damaged"],
            vec!["recover", p, out.to_str().unwrap()],
        ] {
            let (code, _, err) = exec("recorder", &args);
            assert_eq!(code, Some(1), "{args:?}: {err}");
            let line = one_line(&err, &format!("recorder: {p}: not an MCAP recording: "));
            assert!(line.ends_with(" at byte 8"), "{line}");
            eprintln!("{args:?}: {line}");
        }
        assert!(!out.exists(), "recover left {}", out.display());
    }
}

/// Runs `recorder record` of `axis` with its `--out` on a fresh tmpfs of `size` in a mount
/// namespace of its own (so the mount cannot outlive the test), until it fails (exit code
/// 1); returns its last line, all its stderr, and a copy of what the tmpfs held afterwards.
/// With `full`, a one-byte file takes the tmpfs's every page before the recorder starts.
fn record_onto_tmpfs(
    axis: &str,
    dir: &Path,
    size: &str,
    full: bool,
) -> (String, String, Option<PathBuf>) {
    let mnt = dir.join(format!("mnt-{size}"));
    let kept = dir.join(format!("kept-{size}.mcap"));
    let log = dir.join(format!("recorder-{size}.log"));
    std::fs::create_dir_all(&mnt).unwrap();
    let _ = std::fs::remove_file(&kept);
    let script = r#"mount -t tmpfs -o size="$SIZE" tmpfs "$MNT" || exit 90
if [ -n "$FULL" ]; then printf x > "$MNT/filler" || exit 91; fi
"$RECORDER" --axis "$AXIS" record --out "$MNT/run.mcap" 2>"$LOG"
rc=$?
if [ -e "$MNT/run.mcap" ]; then cp "$MNT/run.mcap" "$KEPT"; fi
exit $rc"#;
    let mut child = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", script])
        .env("SIZE", size)
        .env("FULL", if full { "1" } else { "" })
        .env("MNT", &mnt)
        .env("RECORDER", bin("recorder"))
        .env("AXIS", axis)
        .env("LOG", &log)
        .env("KEPT", &kept)
        .spawn()
        .expect("unshare");
    let t0 = Instant::now();
    let code = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s.code().expect("exit code");
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!(
                "the recorder on a {size} tmpfs did not stop: {:?}",
                std::fs::read_to_string(&log)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_ne!(
        code, 90,
        "mount -t tmpfs failed in a private mount namespace"
    );
    assert_ne!(code, 91, "the filler did not fit on the {size} tmpfs");
    let err = std::fs::read_to_string(&log).unwrap_or_default();
    assert_eq!(code, 1, "{err}");
    let line = err.trim().lines().last().unwrap_or_default().to_string();
    eprintln!("{}{size} tmpfs: {line}", if full { "full " } else { "" });
    (line, err, kept.exists().then_some(kept))
}

#[test]
fn a_full_disk_is_named_and_leaves_no_empty_file_and_a_valid_one_with_what_was_written() {
    let _rt = realtime_turn();
    let axis = axis("dmg-full");
    let stack = wafer_stack(&axis, "", true);
    let dir = stack.dir.clone();
    // The lockstep loop runs free (no move needed): every stream flows.

    // Room for a few chunks: the error names the cause and the file holds what reached the
    // disk, closed as a valid file that the Python reader reads too.
    let (line, err, kept) = record_onto_tmpfs(&axis, &dir, "1m", false);
    assert!(
        line.starts_with("recorder: cannot write ")
            && line.contains("/run.mcap: No space left on device")
            && line.contains("is incomplete: it holds the "),
        "{err}"
    );
    let messages: u64 = line
        .split("it holds the ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .expect("a message count");
    let kept = kept.expect("the file is kept");
    let info = info_json(&kept, &[]);
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["messages"], messages, "{info}");
    assert!(messages > 1000, "{info}");
    let out = Command::new(mcap_python())
        .args([
            "-c",
            "import sys; from mcap.reader import make_reader; \
             print(sum(1 for _ in make_reader(open(sys.argv[1], 'rb')).iter_messages()))",
            kept.to_str().unwrap(),
        ])
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        messages.to_string()
    );

    // No room for the header: nothing was recorded, so no file is left. (A disk with room for
    // the header alone is not this case: the daemon's identity, a metadata record, arrives
    // after the first messages and closes their chunk, which a few hundred bytes then hold.)
    let (line, err, kept) = record_onto_tmpfs(&axis, &dir, "4k", true);
    assert!(
        line.contains("/run.mcap: No space left on device")
            && line.contains("nothing had been recorded, so ")
            && line.ends_with("/run.mcap is removed"),
        "{err}"
    );
    assert_eq!(kept, None);
    stack.stop(&axis);
}
