//! The command line: one-line help, and bad arguments refused with the reason. (Being an
//! integration test of this package, it also makes `cargo test` build the `recorder` binary
//! that the end-to-end tests in `tests/` start.)

use std::process::Command;

fn recorder(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_recorder"))
        .args(args)
        .output()
        .expect("run recorder");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn help_says_what_it_does_and_lists_the_four_commands() {
    let (code, out, _) = recorder(&["--help"]);
    assert_eq!(code, Some(0));
    assert!(out.starts_with("Records a servo axis to MCAP"), "{out}");
    for cmd in ["record", "info", "replay", "recover"] {
        assert!(out.contains(cmd), "{cmd} missing from {out}");
    }
}

#[test]
fn bad_sizes_durations_axes_and_speeds_are_refused_with_the_reason() {
    for (args, why) in [
        (
            vec![
                "--axis",
                "a",
                "record",
                "--out",
                "x.mcap",
                "--max-size",
                "0",
            ],
            "expected a positive number of bytes",
        ),
        (
            vec![
                "--axis",
                "a",
                "record",
                "--out",
                "x.mcap",
                "--max-duration",
                "0s",
            ],
            "expected a positive number of seconds",
        ),
        (vec!["--axis", "a/b", "info", "x.mcap"], "--axis"),
        (vec!["record", "--out", "x.mcap"], "record needs --axis"),
        (vec!["replay", "x.mcap", "--speed", "0"], "--speed 0"),
        (
            vec!["replay", "x.mcap", "--speed", "2", "--lockstep"],
            "cannot be used with",
        ),
    ] {
        let (code, _, err) = recorder(&args);
        assert!(matches!(code, Some(1) | Some(2)), "{args:?}: {err}");
        assert!(err.contains(why), "{args:?}: {err}");
    }
}
