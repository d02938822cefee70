//! The daemon's status, as a table for the operator or one JSON object.

use ipc_types::{
    ClockKind, DurationStats, FaultCause, RevertCause, ServoState, StatusSample, get_str,
};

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
        "state": ServoState::name_of(s.state),
        "cycle": s.cycle,
        "cycles": s.cycles,
        "law": s.law_name(),
        "rate_hz": s.rate_hz,
        "clock": ClockKind::name_of(s.clock),
        "realtime_ok": s.realtime_ok == 1,
        "gains_version": s.gains_version,
        "gains_past_limit": s.gains_past_limit == 1,
        "gains_trial": s.gains_trial == 1,
        "committed_version": s.committed_version,
        "reverts": s.reverts,
        "last_revert": RevertCause::name_of(s.last_revert),
        "revert_cycle": s.revert_cycle,
        "fault_active": s.fault_active == 1,
        "last_fault": FaultCause::name_of(s.last_fault),
        "fault_cycle": s.fault_cycle,
        "fault_detail": get_str(&s.fault_detail),
        "latency": stats_json(&s.latency),
        "compute": stats_json(&s.compute),
        "command_delay": stats_json(&s.command_delay),
        "late_commands": s.late_commands,
        "late_commands_per_million": per_million(s.late_commands, s.cycles),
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

fn per_million(n: u64, of: u64) -> f64 {
    if of == 0 {
        0.0
    } else {
        n as f64 * 1e6 / of as f64
    }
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
        ServoState::name_of(s.state),
        s.cycle,
        s.law_name(),
        s.rate_hz,
        ClockKind::name_of(s.clock),
        if s.realtime_ok == 1 {
            "ok"
        } else {
            "NOT granted"
        }
    );
    line("wake-up", &s.latency);
    line("compute", &s.compute);
    line("cmd delay", &s.command_delay);
    println!(
        "late commands {} ({:.0} per million cycles)",
        s.late_commands,
        per_million(s.late_commands, s.cycles)
    );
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
        "position {:.9} m  error {:.3e} m  command {:.3} N  gains v{}{}",
        s.position_m,
        s.error_m,
        s.command_n,
        s.gains_version,
        if s.gains_past_limit == 1 {
            " (PAST the κ/ε stability bound: set with --past-stability-limit)"
        } else {
            ""
        }
    );
    if s.gains_trial == 1 {
        println!(
            "gains on trial: back to the committed v{} when the lease ends",
            s.committed_version
        );
    }
    if s.reverts > 0 {
        println!(
            "trials withdrawn {}, the last at cycle {}: {}",
            s.reverts,
            s.revert_cycle,
            RevertCause::name_of(s.last_revert)
        );
    }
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
