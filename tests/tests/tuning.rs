//! Self-tuning over IPC: `tuner-client tune` and `sweep` against a lockstep daemon and the
//! emulated wafer stage, and `tuner-client offline` on the recording of a realtime session.

use std::time::Duration;

use servo_tests::*;

/// `tuner-client --axis AXIS ARGS.. --json`, parsed.
fn json(axis: &str, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--axis", axis];
    all.extend_from_slice(args);
    all.push("--json");
    let out = run("tuner-client", &all);
    assert!(
        out.status.success(),
        "tuner-client {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn costs(rows: &serde_json::Value, verdict: &str) -> Vec<f64> {
    rows.as_array()
        .unwrap()
        .iter()
        .filter(|r| r["verdict"] == verdict)
        .map(|r| r["cost"].as_f64().unwrap())
        .collect()
}

#[test]
fn tune_over_ipc_in_lockstep_reaches_the_least_cost_from_each_start_of_fig5_and_the_shipped_gains()
{
    let _rt = realtime_turn();
    let axis = axis("tune");
    let stack = wafer_stack(&axis, "", true);
    let dir = &stack.dir;
    // The least cost over Fig. 5's domain, from the default grid of simulated experiments.
    let out = dir.join("grid");
    let o = run(
        "tuner-client",
        &[
            "sweep",
            "--simulate",
            "--starts",
            "140,0.015",
            "--iterations",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let grid: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    let least = grid["grid_min"]["cost"].as_f64().unwrap();
    let model = control::models::seed000();
    let limit = control::ismc::stability::boundary_layer_gain_limit(
        &model.plant(),
        &model.controller(),
        model.mass_kg(),
        control::ismc::Derivative::Bdf2,
        1e9,
    )
    .unwrap()
    .unwrap()
    .max_kappa_over_eps;
    for start in ["20,0.015", "140,0.015", "20,0.002", "140,0.002", "40,0.02"] {
        let live = json(
            &axis,
            &[
                "tune",
                "--from",
                start,
                "--iterations",
                "40",
                "--reset-law",
                "--commit",
            ],
        );
        let sim = json(
            &axis,
            &["tune", "--from", start, "--iterations", "1", "--simulate"],
        );
        let rows = &live["iterations"];
        eprintln!(
            "from {start}: best {} after {} experiments (first J {}, simulation {}), the grid's least {least:e}",
            live["best"],
            rows.as_array().map_or(0, Vec::len),
            rows[0]["cost"],
            sim["iterations"][0]["cost"]
        );
        assert!(all_or_converged(rows, 40), "{rows}");
        // With the law reset before each experiment, the experiment over IPC is the simulated
        // one but for the noise (another stretch of the same seeded sequence) and the stage's
        // last nanometres of settling. Past the boundary-layer stability limit the loop
        // chatters and J depends on the noise: no such comparison there.
        let (j_live, j_sim) = (
            rows[0]["cost"].as_f64().unwrap(),
            sim["iterations"][0]["cost"].as_f64().unwrap(),
        );
        let (k, e) = (
            rows[0]["tried"]["kappa"].as_f64().unwrap(),
            rows[0]["tried"]["eps"].as_f64().unwrap(),
        );
        if k / e < limit {
            assert!(
                (j_live / j_sim - 1.0).abs() < 1e-2,
                "{start}: J {j_live} over IPC, {j_sim} simulated"
            );
        }
        let accepted = costs(rows, "accepted");
        assert!(
            accepted.windows(2).all(|w| w[1] < w[0]),
            "{start}: accepted costs must fall: {accepted:?}"
        );
        let best = live["best"]["cost"].as_f64().unwrap();
        assert!(
            best <= 1.05 * least,
            "{start}: ended at J {best:e}, the grid's least is {least:e}"
        );
        // Every experiment ran with its own gains version, one after the other.
        let versions: Vec<u64> = rows
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["version"].as_u64().unwrap())
            .collect();
        assert!(versions.windows(2).all(|w| w[1] > w[0]), "{versions:?}");
        // The best gains are committed: in force, and no trial.
        let g = json(&axis, &["gains", "get"]);
        assert_eq!(g["kappa"], live["best"]["kappa"]);
        assert_eq!(g["eps"], live["best"]["eps"]);
        assert_eq!(g["trial"], false);
        assert_eq!(g["version"], g["committed_version"]);
    }
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["state"], "enabled", "{st}");
}

#[test]
fn sweep_over_ipc_writes_the_grid_the_paths_and_the_picture() {
    let _rt = realtime_turn();
    let axis = axis("sweep");
    let stack = wafer_stack(&axis, "", true);
    let dir = &stack.dir;
    let out = dir.join("fig5");
    let o = run(
        "tuner-client",
        &[
            "--axis",
            &axis,
            "sweep",
            "--kappa",
            "40:140:3",
            "--eps",
            "0.003:0.015:2",
            "--starts",
            "140,0.015",
            "--iterations",
            "3",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    eprintln!("{text}");
    let csv = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let grid: Vec<(f64, f64, f64)> = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (f[0], f[1], f[2])
        })
        .collect();
    assert_eq!(grid.len(), 6, "{csv}");
    let min = grid.iter().min_by(|a, b| a.2.total_cmp(&b.2)).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(summary["grid_min"]["kappa"].as_f64().unwrap(), min.0);
    assert_eq!(summary["grid_min"]["eps"].as_f64().unwrap(), min.1);
    assert_eq!(
        summary["paths"][0]["iterations"].as_array().unwrap().len(),
        3
    );
    let paths = std::fs::read_to_string(out.join("paths.csv")).unwrap();
    assert_eq!(paths.lines().count(), 4, "{paths}");
    let png = std::fs::read(out.join("sweep.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn a_stall_injected_in_a_realtime_session_repeats_its_experiment_and_offline_gives_the_live_table()
{
    let _rt = realtime_turn();
    let axis = axis("offline");
    // The emulator drops 25 samples (5 ms) twice during the second experiment's move (its
    // gains take effect near cycle 9,800, its move runs from about 12,300 to 14,600): the
    // plant holds a force the loop no longer updates. (At rest the held force is the one the
    // law would command: a drop there disturbs nothing, and the experiment rightly counts.)
    let drop = "[[fault]]\nkind = \"drop\"\nfrom_cycle = 12900\ncycles = 25\n\
                [[fault]]\nkind = \"drop\"\nfrom_cycle = 14000\ncycles = 25\n";
    let stack = Stack::start(
        &axis,
        &ismc_daemon_config(&axis, RT, 250),
        &braked(wafer_plant_config(&axis, 100, drop)),
        &[],
    );
    command_ok(&axis, &["enable"]);
    let dir = &stack.dir;
    let file = dir.join("session.mcap");
    let mut rec = start_recorder(
        &axis,
        dir,
        &file,
        &["--daemon-config", dir.join("servo.toml").to_str().unwrap()],
    );
    let o = run(
        "tuner-client",
        &[
            "--axis",
            &axis,
            "tune",
            "--from",
            "100,0.005",
            "--iterations",
            "3",
            "--json",
        ],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let live: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    // Without --commit the session's trials end: the committed (configured) gains are back,
    // and the best is offered for `gains commit`.
    let g = gains_json(&axis);
    assert_eq!(
        (g["kappa"].as_f64(), g["trial"].as_bool()),
        (Some(40.0), Some(false)),
        "{g}"
    );
    let msg = command_ok(&axis, &["gains", "commit"]);
    assert!(
        msg.contains(&format!(
            "kappa {}",
            live["best"]["kappa"].as_f64().unwrap()
        )),
        "{msg} / {}",
        live["best"]
    );
    // The injected stall's experiment (and any the VM's stalls disturbed) was run again.
    assert!(
        stderr.contains("tuner-client: repeating the experiment: "),
        "the disturbed experiment was repeated: {stderr}"
    );
    let (offline, _) = from_the_recording(&mut rec, &["offline", file.to_str().unwrap(), "--json"]);
    let offline: serde_json::Value = serde_json::from_str(&offline).expect("JSON");
    eprintln!(
        "live {}\noffline {}",
        live["iterations"], offline["iterations"]
    );
    assert_eq!(offline["iterations"], live["iterations"]);
    // Garbage is a clear error, not a panic.
    let junk = write(dir, "junk.mcap", "not a recording");
    let o = run("tuner-client", &["offline", junk.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not an MCAP file"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
