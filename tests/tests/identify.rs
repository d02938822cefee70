//! `tuner-client identify` over IPC (issue 16): the daemon adds the multisine to its command,
//! the tuner estimates the plant FRF in closed loop and fits the seed-000 structure. Lockstep
//! on the shipped and on a perturbed emulated stage against the tolerances; the
//! refusals; and `identify --from` on the recording of a realtime run, bit for bit.

use std::path::Path;
use std::time::Duration;

use control::ident::StageParams;
use control::ismc::stability::kappa_over_eps_limit;
use control::models::{SEED000_JSON, StageModelFile};
use servo_tests::*;

const T: f64 = 1.0 / 5000.0;
const BAND: &str = "4:1500";

/// The ISMC daemon of the other e2e tests, allowed a 50 N excitation.
fn daemon_config(axis: &str, rt: &str) -> String {
    format!(
        "{}[excitation]\nmax_peak_n = 50.0\n",
        ismc_daemon_config(axis, rt, 250)
    )
}

/// The emulated wafer stage, braked while disabled, with `[plant.perturb]` keys.
fn plant_config(axis: &str, perturb: &str, lockstep: bool) -> String {
    let mut cfg = braked(wafer_plant_config(axis, 100, ""));
    if !perturb.is_empty() {
        cfg = cfg.replace(
            "model = \"seed000\"\n",
            &format!("model = \"seed000\"\n[plant.perturb]\n{perturb}\n"),
        );
    }
    if lockstep { calm(cfg) } else { cfg }
}

fn identify(axis: &str, out: &Path, extra: &[&str]) -> (bool, String, String) {
    identify_over(axis, out, "64", extra)
}

/// [`identify`] over `periods` periods of the signal.
fn identify_over(axis: &str, out: &Path, periods: &str, extra: &[&str]) -> (bool, String, String) {
    let mut args = vec![
        "--axis",
        axis,
        "identify",
        "--band",
        BAND,
        "--amplitude",
        "20",
        "--periods",
        periods,
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let o = run("tuner-client", &args);
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn limit(params: &StageParams) -> f64 {
    let text = params
        .model_file_json(SEED000_JSON, serde_json::json!({}))
        .unwrap();
    kappa_over_eps_limit(
        &StageModelFile::from_json(&text).unwrap(),
        control::ismc::Derivative::Bdf2,
        0.0,
    )
    .unwrap()
    .unwrap()
}

/// The tolerances: the measured FRF (frf.csv) within 1 dB and 5° of `truth` over the
/// band where the coherence exceeds 0.9, the mass within 2 %, both resonances within 1 %,
/// the κ/ε limit of the fitted model file within 5 % of the truth's.
fn check(out: &Path, v: &serde_json::Value, truth: &StageParams, what: &str) {
    let band = &v["coherence_above_0_9_hz"];
    let (lo, hi) = (band[0].as_f64().unwrap(), band[1].as_f64().unwrap());
    let csv = std::fs::read_to_string(out.join("frf.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let f: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    let h = truth.response(&f, T);
    let (mut worst_db, mut worst_deg) = (0.0f64, 0.0f64);
    for (r, h) in rows.iter().zip(&h) {
        if r[0] < lo || r[0] > hi {
            continue;
        }
        // measured / truth, as magnitude ratio and phase difference
        let (m_abs, m_arg) = (r[1].hypot(r[2]), r[2].atan2(r[1]));
        let mut dphi = m_arg - h.arg();
        while dphi > std::f64::consts::PI {
            dphi -= 2.0 * std::f64::consts::PI;
        }
        while dphi < -std::f64::consts::PI {
            dphi += 2.0 * std::f64::consts::PI;
        }
        worst_db = worst_db.max((20.0 * (m_abs / h.norm()).log10()).abs());
        worst_deg = worst_deg.max(dphi.to_degrees().abs());
    }
    let rel = |key: &str, want: f64| v[key].as_f64().unwrap() / want - 1.0;
    let mode = |i: usize| v["modes"][i]["f_hz"].as_f64().unwrap();
    let lim = v["kappa_over_eps_limit"]["fitted"].as_f64().unwrap();
    eprintln!(
        "{what}: coherence > 0.9 over {lo}-{hi} Hz: worst {worst_db:.3} dB {worst_deg:.3}°; \
         m {} ({:+.3} %), f1 {} ({:+.3} %), f2 {} ({:+.3} %), κ/ε limit {lim:.0} (truth {:.0})",
        v["mass_kg"],
        100.0 * rel("mass_kg", truth.mass_kg),
        mode(0),
        100.0 * (mode(0) / truth.f1_hz - 1.0),
        mode(1),
        100.0 * (mode(1) / truth.f2_hz - 1.0),
        limit(truth)
    );
    assert!(
        lo <= 10.0 && hi >= 500.0,
        "{what}: coherent band {lo}-{hi} Hz"
    );
    assert!(worst_db < 1.0, "{what}: {worst_db} dB");
    assert!(worst_deg < 5.0, "{what}: {worst_deg}°");
    assert!(
        rel("mass_kg", truth.mass_kg).abs() < 0.02,
        "{what}: mass {v}"
    );
    assert!((mode(0) / truth.f1_hz - 1.0).abs() < 0.01, "{what}: f1 {v}");
    assert!((mode(1) / truth.f2_hz - 1.0).abs() < 0.01, "{what}: f2 {v}");
    assert!((lim / limit(truth) - 1.0).abs() < 0.05, "{what}: limit {v}");
    let model = std::fs::read_to_string(out.join("model.json")).unwrap();
    let file = StageModelFile::from_json(&model).expect("the written model file loads");
    assert_eq!(file.mass_kg(), v["mass_kg"].as_f64().unwrap());
    for png in ["bode.png", "sensitivity.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png}");
    }
}

#[test]
fn identify_in_lockstep_meets_the_tolerances_on_the_shipped_and_a_perturbed_stage_with_either_signal()
 {
    let _rt = realtime_turn();
    let nominal = StageParams::seed000();
    let mut perturbed = nominal;
    perturbed.mass_kg *= 1.15;
    perturbed.f1_hz *= 0.9;
    let keys = format!(
        "mass_kg = {:?}\nf1_hz = {:?}",
        perturbed.mass_kg, perturbed.f1_hz
    );
    for (what, truth, perturb, signal) in [
        ("nominal", nominal, String::new(), "multisine"),
        ("perturbed", perturbed, keys, "multisine"),
        ("nominal, swept sine", nominal, String::new(), "sweep"),
    ] {
        let axis = axis(&format!("ident-{}", what.replace([',', ' '], "")));
        let stack = Stack::start(
            &axis,
            &daemon_config(&axis, ""),
            &plant_config(&axis, &perturb, true),
            &["--clock", "lockstep"],
        );
        command_ok(&axis, &["enable"]);
        let out = stack.dir.join("identify");
        // 128 periods: at the band's edge (coherence 0.9) one line's phase error has a
        // standard deviation of about 1.7° over 64 periods, so the worst of some hundred
        // lines came to 5.1° in one CI run against the 5° asked; twice the periods, √2 less.
        let (ok, stdout, stderr) = identify_over(&axis, &out, "128", &["--signal", signal]);
        assert!(ok, "{what}: {stderr}");
        let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON object");
        // A sweep spends less of the peak force on its crest than random phases.
        let crest = v["crest_factor"].as_f64().unwrap();
        assert!(
            if signal == "sweep" {
                crest < 2.0
            } else {
                crest > 2.0
            },
            "{what}: crest factor {crest}"
        );
        assert_eq!(v["missed_cycles"], 0, "lockstep misses nothing");
        check(&out, &v, &truth, what);
        if what == "perturbed" {
            // The shipped model is not this stage: the test could fail.
            assert!((v["mass_kg"].as_f64().unwrap() / nominal.mass_kg - 1.0).abs() > 0.1);
        }
        let st = status(&axis, Duration::from_secs(5));
        assert_eq!(st["state"], "enabled", "the axis is left as it was: {st}");
        assert_eq!(
            st["loop_allocations"], 0,
            "the loop played it without allocating: {st}"
        );
        stack.stop(&axis);
    }
}

#[test]
fn identify_is_refused_with_the_reason_unless_enabled_at_rest_within_the_envelope() {
    let _rt = realtime_turn();
    let axis = axis("ident-refused");
    let stack = Stack::start(
        &axis,
        &daemon_config(&axis, ""),
        &plant_config(&axis, "", true),
        &["--clock", "lockstep"],
    );
    let out = stack.dir.join("identify");
    let (ok, _, err) = identify(&axis, &out, &[]);
    assert!(!ok && err.contains("not enabled"), "{err}");
    command_ok(&axis, &["enable"]);
    let o = run(
        "tuner-client",
        &[
            "--axis",
            &axis,
            "identify",
            "--band",
            BAND,
            "--amplitude",
            "60",
            "--periods",
            "4",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("exceeds the envelope"),
        "{err}"
    );
    let o = run(
        "tuner-client",
        &[
            "--axis",
            &axis,
            "identify",
            "--band",
            "4:2600",
            "--periods",
            "4",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("Nyquist"), "{err}");
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["state"], "enabled", "{st}");
    stack.stop(&axis);
}

#[test]
fn identify_from_the_recording_of_a_realtime_run_gives_the_live_result_bit_for_bit() {
    let _rt = realtime_turn();
    let axis = axis("ident-rt");
    let stack = Stack::start(
        &axis,
        &daemon_config(&axis, RT),
        &plant_config(&axis, "", false),
        &[],
    );
    command_ok(&axis, &["enable"]);
    // Not at rest: a slow move (2 s) is under way.
    command_ok(&axis, &["move", "--to", "0.1", "--profile", "slow"]);
    let o = run(
        "tuner-client",
        &[
            "--axis",
            &axis,
            "identify",
            "--band",
            BAND,
            "--periods",
            "4",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("not at rest"), "{err}");
    std::thread::sleep(Duration::from_secs(4));
    let dir = &stack.dir;
    let file = dir.join("identify.mcap");
    let mut rec = start_recorder(&axis, dir, &file, &[]);
    let out = dir.join("live");
    let (ok, live, err) = identify(&axis, &out, &[]);
    assert!(ok, "{err}");
    std::thread::sleep(Duration::from_millis(300));
    let (offline, _) = from_the_recording(
        &mut rec,
        &["identify", "--from", file.to_str().unwrap(), "--json"],
    );
    eprintln!("realtime: {live}");
    assert_eq!(
        offline, live,
        "identify --from the recording must give the live result"
    );
    // In realtime the commands reach the stage a fraction of a period late: the fitted
    // all-pass takes that delay, the mass (below the loop's bandwidth) is unaffected.
    let v: serde_json::Value = serde_json::from_str(live.trim()).unwrap();
    let m = v["mass_kg"].as_f64().unwrap();
    assert!(
        (m / StageParams::seed000().mass_kg - 1.0).abs() < 0.02,
        "{v}"
    );
    stack.stop(&axis);
}

/// `tuner-client --axis AXIS ARGS..`, its stdout parsed as one JSON object.
fn tuner_json(axis: &str, args: &[&str]) -> serde_json::Value {
    let mut all = vec!["--axis", axis];
    all.extend_from_slice(args);
    let o = run("tuner-client", &all);
    assert!(
        o.status.success(),
        "tuner-client {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

/// The least J of a sweep's grid (`sweep.csv`) among its gains inside the stage's
/// boundary-layer stability limit, as "κ,ε" and J. Past the limit the loop chatters and J is
/// a lottery (one pair on the perturbed stage: 5.7e-8 to 1.2e-7 m² in 8 runs), so the least
/// of many draws there is luck, not better gains; the tuner, bounded by its model's limit,
/// does not go there.
fn least_inside(grid: &Path, limit: f64) -> (String, f64) {
    let csv = std::fs::read_to_string(grid.join("sweep.csv")).unwrap();
    csv.lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (v[0], v[1], v[2])
        })
        .filter(|(kappa, eps, _)| *kappa <= limit * eps)
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .map(|(kappa, eps, cost)| (format!("{kappa},{eps}"), cost))
        .expect("grid gains inside the limit")
}

/// Runs of each of the tuned and the grid's best gains whose mean J is compared.
const REPEATS: usize = 4;

#[test]
fn self_tuning_over_ipc_with_the_identified_model_reaches_the_least_cost_of_a_sweep_on_a_perturbed_stage()
 {
    let _rt = realtime_turn();
    let mut truth = StageParams::seed000();
    truth.mass_kg *= 1.15;
    truth.f1_hz *= 0.9;
    let perturb = format!("mass_kg = {:?}\nf1_hz = {:?}", truth.mass_kg, truth.f1_hz);
    let axis = axis("ident-tune");
    let plant = plant_config(&axis, &perturb, true);
    // Measure the stage with the shipped model in the loop, as a user would.
    let stack = Stack::start(
        &axis,
        &daemon_config(&axis, ""),
        &plant,
        &["--clock", "lockstep"],
    );
    command_ok(&axis, &["enable"]);
    let measured = stack.dir.join("identify");
    let (ok, _, err) = identify(&axis, &measured, &[]);
    assert!(ok, "{err}");
    stack.stop(&axis);
    let model = measured.join("model.json");
    let mut rows = Vec::new();
    for (what, extra) in [
        (
            "identified",
            format!("[model]\nfile = {:?}\n", model.to_str().unwrap()),
        ),
        ("shipped", String::new()),
    ] {
        let cfg = daemon_config(&axis, "") + &extra;
        let stack = Stack::start(&axis, &cfg, &plant, &["--clock", "lockstep"]);
        command_ok(&axis, &["enable"]);
        let servo_toml = stack.dir.join("servo.toml");
        let knowledge = ["--daemon-config", servo_toml.to_str().unwrap()];
        // The least cost of Fig. 5's grid of experiments on this stage and this law, inside
        // the stage's κ/ε limit.
        let grid = stack.dir.join("grid");
        let mut args = vec!["sweep", "--out", grid.to_str().unwrap()];
        args.extend(["--starts", "40,0.02", "--iterations", "1", "--reset-law"]);
        args.extend(knowledge);
        let o = run("tuner-client", &[&["--axis", &axis][..], &args].concat());
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (grid_best, grid_cost) = least_inside(&grid, limit(&truth));
        let mut args = vec!["tune", "--from", "40,0.02", "--iterations", "40"];
        args.extend(["--reset-law", "--json"]);
        args.extend(knowledge);
        let tuned = tuner_json(&axis, &args);
        // Each is the least of many experiments, and near the κ/ε limit where the tuner ends
        // J varies by several per cent from run to run with the state an experiment starts
        // from: both are measured again, REPEATS times, and their means compared.
        let gains = |v: &serde_json::Value| format!("{},{}", v["kappa"], v["eps"]);
        let mean_cost = |at: &str| {
            let mut args = vec!["tune", "--from", at, "--iterations", "1"];
            args.extend(["--reset-law", "--json"]);
            args.extend(knowledge);
            let runs: Vec<f64> = (0..REPEATS)
                .map(|_| {
                    tuner_json(&axis, &args)["iterations"][0]["cost"]
                        .as_f64()
                        .unwrap()
                })
                .collect();
            runs.iter().sum::<f64>() / runs.len() as f64
        };
        let (best, least) = (mean_cost(&gains(&tuned["best"])), mean_cost(&grid_best));
        eprintln!(
            "perturbed stage over IPC, law and tuner on the {what} model: tuned J {best:.4e} m² \
             at {} ({:+.2} % of the grid's least inside the stage's κ/ε limit, {least:.4e} at \
             {grid_best}; means of {REPEATS} runs; in the sweep and the tuning {grid_cost:.4e} \
             and {:.4e})",
            gains(&tuned["best"]),
            100.0 * (best / least - 1.0),
            tuned["best"]["cost"].as_f64().unwrap(),
        );
        rows.push((what, best, least));
        stack.stop(&axis);
    }
    let (_, tuned, least) = rows[0];
    assert!(
        tuned <= 1.05 * least,
        "identified model: tuned {tuned:e} vs the grid's least {least:e}"
    );
    eprintln!(
        "tuned with the identified model / tuned with the shipped model: {:.3}",
        tuned / rows[1].1
    );
}
