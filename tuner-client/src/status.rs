//! The daemon's status, as a table for the operator or one JSON object.

use ipc_types::{DurationStats, FaultCause, ServoState, StatusSample, get_str};

/// Prints `s` as text or JSON.
pub fn print(axis: &str, s: &StatusSample, json: bool) {
    if json {
        println!("{}", to_json(axis, s));
    } else {
        print_text(axis, s);
    }
}

fn stats_json(d: &DurationStats) -> serde_json::Value {
    serde_json::json!({
        "count": d.count, "min_us": d.min_ns as f64 / 1e3, "mean_us": d.mean_ns as f64 / 1e3,
        "p50_us": d.p50_ns as f64 / 1e3, "p99_us": d.p99_ns as f64 / 1e3,
        "p999_us": d.p999_ns as f64 / 1e3, "max_us": d.max_ns as f64 / 1e3,
    })
}

fn to_json(axis: &str, s: &StatusSample) -> serde_json::Value {
    serde_json::json!({
        "axis": axis,
        "protocol": s.protocol,
        "state": ServoState::from_u32(s.state).name(),
        "cycle": s.cycle,
        "cycles": s.cycles,
        "law": get_str(&s.law),
        "rate_hz": s.rate_hz,
        "clock": if s.clock == 1 { "lockstep" } else { "realtime" },
        "realtime_ok": s.realtime_ok == 1,
        "gains_version": s.gains_version,
        "fault_active": s.fault_active == 1,
        "last_fault": FaultCause::from_u32(s.last_fault).name(),
        "fault_cycle": s.fault_cycle,
        "fault_detail": get_str(&s.fault_detail),
        "latency": stats_json(&s.latency),
        "compute": stats_json(&s.compute),
        "overruns": s.overruns,
        "missed_samples": s.missed_samples,
        "late_samples": s.late_samples,
        "out_of_sequence": s.out_of_sequence,
        "non_finite": s.non_finite,
        "stale_setpoints": s.stale_setpoints,
        "trace_dropped": s.trace_dropped,
        "loop_allocations": s.loop_allocations,
        "position_m": s.position_m,
        "error_m": s.error_m,
        "command_n": s.command_n,
    })
}

fn print_text(axis: &str, s: &StatusSample) {
    let us = |ns: u64| ns as f64 / 1e3;
    let line = |name: &str, d: &DurationStats| {
        println!(
            "{name:<10} min {:.1} µs  mean {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  ({} samples)",
            us(d.min_ns),
            us(d.mean_ns),
            us(d.p99_ns),
            us(d.p999_ns),
            us(d.max_ns),
            d.count
        )
    };
    println!(
        "axis {axis}: {}  cycle {}  law {}  {:.0} Hz {}  rt {}",
        ServoState::from_u32(s.state).name(),
        s.cycle,
        get_str(&s.law),
        s.rate_hz,
        if s.clock == 1 { "lockstep" } else { "realtime" },
        if s.realtime_ok == 1 {
            "ok"
        } else {
            "NOT granted"
        }
    );
    line("wake-up", &s.latency);
    line("compute", &s.compute);
    println!(
        "overruns {}  missed {}  late {}  out-of-sequence {}  non-finite {}  trace dropped {}  loop allocations {}",
        s.overruns,
        s.missed_samples,
        s.late_samples,
        s.out_of_sequence,
        s.non_finite,
        s.trace_dropped,
        s.loop_allocations
    );
    println!(
        "position {:.9} m  error {:.3e} m  command {:.3} N  gains v{}",
        s.position_m, s.error_m, s.command_n, s.gains_version
    );
    if s.last_fault != 0 {
        println!(
            "fault: {}{}",
            get_str(&s.fault_detail),
            if s.fault_active == 1 {
                " (active: reset to clear)"
            } else {
                " (cleared)"
            }
        );
    }
}
