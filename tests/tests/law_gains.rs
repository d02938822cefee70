//! The gains of any law over the gains service: PFVSTA on the seed-002 linear motor in
//! lockstep. A change of h1, h2 in the middle of a scan applies at one cycle boundary,
//! bumpless: the surface and the integral of u_sw carry on, and the command moves by what
//! the new gains imply on the same state. Values outside the envelope or the law's rules,
//! and ξ, are refused with the reason and the gains in force stay.

use std::time::Duration;

use control::sta::{AccelGain, Switching};
use ipc_types::{ServoState, TraceSample};
use servo_tests::*;

/// The ranges of the live parameters: h1, h2 up to 500 at rest, their slopes up to 1.
const ENVELOPE: &str = "\n[gain_envelope.ranges]\nh1_base = [0.0, 500.0]\nh2_base = [0.0, 500.0]\n\
    h1_per_accel = [0.0, 1.0]\nh2_per_accel = [0.0, 1.0]\n";

/// A long Fig. 6a scan (10 s at 0.12 m/s), so a request lands inside it even in lockstep.
const SCAN: &str = "\n[scans.long]\nidle_s = 0.05\nad_s = 0.012\nscan_s = 10.0\nhold_s = 0.05\naccel_mps2 = 10.0\n";

/// K̄ of the shipped nominal plant, ΔT at 10 kHz.
const K_NOMINAL: f64 = 4.0;
const PERIOD_S: f64 = 1e-4;

/// u_sw at `now` from the integral the cycle before left, with gains h1, h2: the law's (10)
/// in backward Euler, z(k) = z(k−1) + ΔT h2 Φ2(s(k))/K̄, u_sw = −h1 Φ1(s(k))/K̄ − z(k).
fn u_sw(
    before: &TraceSample,
    h_before: (AccelGain, AccelGain),
    now: &TraceSample,
    h: (AccelGain, AccelGain),
) -> f64 {
    let phi = |s: &TraceSample| Switching::Proposed.phi(s.sliding);
    let (phi1_b, _) = phi(before);
    let z_before = -before.u_sw_n - h_before.0.at(before.a_mps2) * phi1_b / K_NOMINAL;
    let (phi1, phi2) = phi(now);
    let z = z_before + PERIOD_S * h.1.at(now.a_mps2) * phi2 / K_NOMINAL;
    -h.0.at(now.a_mps2) * phi1 / K_NOMINAL - z
}

#[test]
fn a_pfvsta_gains_change_mid_scan_applies_at_one_cycle_boundary_bumpless_and_outside_the_envelope_is_refused()
 {
    let _turn = realtime_turn();
    let axis = axis("law-gains");
    let cfg = pfvsta_daemon_config(&axis, "", 10)
        .replace("position_m = 1.0", "position_m = 2.0")
        .replace("max_sample_age_us = 50000", "max_sample_age_us = 2000000")
        .replace("lockstep_timeout_ms = 100", "lockstep_timeout_ms = 1000");
    let stack = Stack::start(
        &axis,
        &(cfg + ENVELOPE + SCAN),
        &calm(linear_plant_config(&axis, 10_000)),
        &["--clock", "lockstep"],
    );
    let before = gains_json(&axis);
    assert_eq!(
        (
            before["law"].as_str(),
            before["h1_base"].as_f64(),
            before["h2_base"].as_f64(),
            before["version"].as_u64()
        ),
        (Some("pfvsta"), Some(40.0), Some(20.0), Some(0)),
        "{before}"
    );
    let trace = record_trace(&axis);
    command_ok(&axis, &["enable"]);
    let scan_start = cycle_in(&command_ok(&axis, &["scan", "--profile", "long"]));
    // The scan: 0.05 s idle, then 0.012 s of acceleration and 10 s at speed. A lockstep loop
    // may run far faster than real time: wait until it is at speed.
    wait_status(&axis, Duration::from_secs(10), "the scan at speed", |s| {
        s["cycle"].as_u64().unwrap() > scan_start + 700
    });
    let (ok, text) = tuner(&axis, &["gains", "set", "h1_base=60", "h2_base=30"]);
    assert!(ok, "{text}");
    let after = gains_json(&axis);
    assert_eq!(
        (
            after["h1_base"].as_f64(),
            after["h2_base"].as_f64(),
            after["k1"].as_f64(),
            after["version"].as_u64()
        ),
        (Some(60.0), Some(30.0), Some(33.0), Some(1)),
        "only the named parameters change: {after}"
    );
    let switch = after["effective_cycle"].as_u64().unwrap();
    assert!(
        switch > scan_start + 620 && switch < scan_start + 100_000,
        "the change at {switch} is inside the scan's constant-velocity part from {scan_start}"
    );

    // Refusals: outside the envelope, a coefficient of the surface, a name the law lacks.
    for (args, why) in [
        (
            &["h1_base=900"][..],
            "h1_base 900 is outside the gain envelope [0, 500]; the running gains stay",
        ),
        (
            &["h2_per_accel=-1"][..],
            "h1 and h2 must be finite and >= 0",
        ),
        (
            &["xi=0.6"][..],
            "xi sets the fractional operator's weights: change it in the config and restart",
        ),
        (&["a=1.5"][..], "a must be in (0, 1], got 1.5"),
        (
            &["k2=20000"][..],
            "k2 has no range in gain_envelope.ranges: it stays at its configured 10000",
        ),
        (&["kappa=40"][..], "no parameter \"kappa\""),
    ] {
        let (ok, text) = tuner(&axis, &[&["gains", "set"][..], args].concat());
        assert!(!ok && text.contains(why), "{args:?}: {text}");
    }
    let still = gains_json(&axis);
    assert_eq!(
        still, after,
        "a refusal leaves the gains in force as they were"
    );

    wait_status(&axis, Duration::from_secs(120), "the scan to end", |s| {
        s["cycle"].as_u64().unwrap_or(0) > switch + 10_000
    });
    let st = status(&axis, Duration::from_secs(5));
    assert_eq!(st["loop_allocations"], 0, "the loop allocated: {st}");
    stack.stop(&axis);
    let samples = trace.finish();

    // One boundary: version 0 up to the acknowledged cycle, 1 from it on.
    let at = |c: u64| {
        samples
            .iter()
            .rfind(|s| s.cycle == c)
            .unwrap_or_else(|| panic!("cycle {c} is in the trace"))
    };
    let (two_before, old, new) = (at(switch - 2), at(switch - 1), at(switch));
    for s in [two_before, old, new] {
        assert_eq!(s.state, ServoState::Enabled as u32, "{s:?}");
    }
    assert_eq!((old.gains_version, new.gains_version), (0, 1));
    let versions: Vec<u64> = samples
        .iter()
        .filter(|s| s.cycle >= scan_start)
        .map(|s| s.gains_version)
        .collect();
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "the version changes once"
    );

    // Bumpless as specified: the integral of u_sw carries on (not reset, not rescaled) and
    // u moves by what the new h1, h2 imply on the same s; the old ones held the cycle before.
    let h = |b1, b2| {
        (
            AccelGain {
                per_accel: 0.01,
                base: b1,
            },
            AccelGain {
                per_accel: 0.01,
                base: b2,
            },
        )
    };
    let (h_old, h_new) = (h(40.0, 20.0), h(60.0, 30.0));
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-3);
    assert!(
        close(old.u_sw_n, u_sw(two_before, h_old, old, h_old)),
        "{old:?}"
    );
    let implied = u_sw(old, h_old, new, h_new);
    assert!(
        close(new.u_sw_n, implied),
        "u_sw {} V, the new gains imply {implied} V",
        new.u_sw_n
    );
    let unchanged = u_sw(old, h_old, new, h_old);
    assert!(
        (implied - unchanged).abs() > 1e-6,
        "the change shows in u: {implied} vs {unchanged}"
    );
    // The equivalent control (the surface's, with the fractional memory) does not jump.
    let step = |a: &TraceSample, b: &TraceSample| (b.u_fb_n - a.u_fb_n).abs();
    let i = samples.iter().position(|s| std::ptr::eq(s, new)).unwrap();
    let usual = samples[i - 100..i]
        .windows(2)
        .map(|w| step(&w[0], &w[1]))
        .fold(0.0, f64::max);
    assert!(
        step(old, new) <= 5.0 * usual + 1e-9,
        "u_eq jumped {} V (usual ≤ {usual} V)",
        step(old, new)
    );
}
