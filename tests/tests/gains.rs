//! The gains service, live in a realtime run: a new (κ, ε) takes effect at a cycle boundary,
//! visible in the trace by version, without resetting the law; bad gains are refused with a
//! reason and the running gains stay.

use std::time::Duration;

use servo_tests::*;

const ENVELOPE: &str =
    "\n[gain_envelope]\nkappa_min = 0.0\nkappa_max = 500.0\neps_min = 1e-4\neps_max = 1.0\n";

#[test]
fn gains_set_takes_effect_at_a_cycle_boundary_and_bad_gains_are_refused() {
    let axis = axis("gains-live");
    let stack = Stack::start(
        &axis,
        &(ismc_daemon_config(&axis, RT, 5000) + ENVELOPE),
        &wafer_plant_config(&axis, 1000, ""),
        &[],
    );
    command_ok(&axis, &["enable"]);
    let before = gains_json(&axis);
    assert_eq!(
        (
            before["kappa"].as_f64(),
            before["eps"].as_f64(),
            before["version"].as_u64()
        ),
        (Some(40.0), Some(0.02), Some(0))
    );

    let trace = record_trace(&axis);
    command_ok(&axis, &["move", "--to", "0.05", "--profile", "slow"]);
    std::thread::sleep(Duration::from_millis(300));
    let (ok, text) = tuner(&axis, &["gains", "set", "--kappa", "100", "--eps", "0.005"]);
    assert!(ok, "{text}");
    std::thread::sleep(Duration::from_millis(300));
    let samples = trace.finish();
    let after = gains_json(&axis);
    assert_eq!(
        (
            after["kappa"].as_f64(),
            after["eps"].as_f64(),
            after["version"].as_u64()
        ),
        (Some(100.0), Some(0.005), Some(1))
    );
    let switch = after["effective_cycle"].as_u64().unwrap();

    // Versions in the trace: 0 up to the boundary, 1 from it on, in cycle order.
    let i = samples
        .iter()
        .position(|s| s.gains_version == 1)
        .expect("a sample with the new gains");
    assert_eq!(
        samples[i].cycle, switch,
        "the first v1 sample is the acknowledged cycle"
    );
    assert!(
        i > 100 && samples.len() - i > 100,
        "the trace spans the change: {i} of {}",
        samples.len()
    );
    assert!(samples[..i].iter().all(|s| s.gains_version == 0));
    assert!(samples[i..].iter().all(|s| s.gains_version == 1));
    // Realtime on this VM: a tick without a fresh sample repeats the last sample's cycle, and a
    // stall skips cycles, so the order is non-decreasing rather than contiguous.
    let bad: Vec<(u64, u64)> = samples
        .windows(2)
        .filter(|w| w[1].cycle < w[0].cycle)
        .map(|w| (w[0].cycle, w[1].cycle))
        .take(5)
        .collect();
    assert!(
        bad.is_empty(),
        "trace out of cycle order: {bad:?} of {}",
        samples.len()
    );

    // The switching part follows the gains of its version; the rest of the law kept its state.
    let sw = |s: &ipc_types::TraceSample, k: f64, e: f64| k * (s.sliding / e).clamp(-1.0, 1.0);
    let (old, new) = (&samples[i - 1], &samples[i]);
    assert!((old.u_sw_n - sw(old, 40.0, 0.02)).abs() < 1e-9, "{old:?}");
    assert!((new.u_sw_n - sw(new, 100.0, 0.005)).abs() < 1e-9, "{new:?}");
    let step = |a: &ipc_types::TraceSample, b: &ipc_types::TraceSample| (b.u_fb_n - a.u_fb_n).abs();
    let usual = samples[i - 100..i]
        .windows(2)
        .map(|w| step(&w[0], &w[1]))
        .fold(0.0, f64::max);
    assert!(
        step(old, new) <= 5.0 * usual + 1e-6,
        "u_fb jumped {} N at the switch (usual ≤ {usual} N)",
        step(old, new)
    );
    let du = (new.u_n - old.u_n).abs();
    let implied =
        (new.u_sw_n - old.u_sw_n).abs() + step(old, new) + (new.u_ff_n - old.u_ff_n).abs();
    assert!(
        du <= implied + 1e-9,
        "command jumped {du} N, the gains imply {implied} N"
    );

    // Bad gains: refused with the reason; the running ones stay.
    for (k, e, why) in [
        ("nan", "0.005", "finite"),
        ("-1", "0.005", ">= 0"),
        ("600", "0.005", "envelope"),
        ("100", "0", "eps"),
    ] {
        let (ok, text) = tuner(&axis, &["gains", "set", "--kappa", k, "--eps", e]);
        assert!(!ok, "κ={k} ε={e} was accepted: {text}");
        assert!(
            text.contains(why) && text.contains("running gains stay"),
            "{text}"
        );
    }
    let still = gains_json(&axis);
    assert_eq!(
        (
            still["kappa"].as_f64(),
            still["eps"].as_f64(),
            still["version"].as_u64()
        ),
        (Some(100.0), Some(0.005), Some(1))
    );

    // A huge gain is refused with its whole reason, its number short.
    let (ok, text) = tuner(
        &axis,
        &["gains", "set", "--kappa", "1e300", "--eps", "0.02"],
    );
    assert!(
        !ok && text
            .contains("kappa 1e300 is outside the gain envelope [0, 500]; the running gains stay"),
        "{text}"
    );

    // Far past the κ/ε stability bound: refused, unless asked for; the status says so.
    let far = ["gains", "set", "--kappa", "500", "--eps", "1e-4"];
    let (ok, text) = tuner(&axis, &far);
    assert!(
        !ok && text.contains("past the stability bound")
            && text.contains("--past-stability-limit overrides")
            && !text.contains("(cut:"),
        "the reason and the override reach the operator whole: {text}"
    );
    let (ok, text) = tuner(&axis, &[&far[..], &["--past-stability-limit"]].concat());
    assert!(
        ok && text.contains("PAST the κ/ε stability bound"),
        "{text}"
    );
    wait_status(
        &axis,
        Duration::from_secs(5),
        "the status to show the override",
        |s| s["gains_past_limit"] == true,
    );
    let (ok, text) = tuner(&axis, &["gains", "set", "--kappa", "100", "--eps", "0.005"]);
    assert!(ok, "{text}");
    wait_status(
        &axis,
        Duration::from_secs(5),
        "the override to clear",
        |s| s["gains_past_limit"] == false,
    );

    stack.stop(&axis);
}
