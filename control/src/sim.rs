//! Closed-loop simulation in one process: a stage (plant, disturbances, noise, delay) and a
//! law, one sample at a time, in the order the two processes use (measure, compute, apply).

use serde::Serialize;

use crate::law::{Law, Setpoint};
use crate::stage::{DelayedInput, Plant, Stage};

/// Every signal of a run, one entry per sample.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Trace {
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Setpoint r, m.
    pub r_m: Vec<f64>,
    /// Setpoint velocity, m/s.
    pub v_mps: Vec<f64>,
    /// Setpoint acceleration, m/s².
    pub a_mps2: Vec<f64>,
    /// True position y, m.
    pub y_m: Vec<f64>,
    /// Measured position, m.
    pub y_meas_m: Vec<f64>,
    /// Error e = r − y_measured, m.
    pub e_m: Vec<f64>,
    /// The law's sliding variable.
    pub sliding: Vec<f64>,
    /// Feedforward force, N.
    pub u_ff_n: Vec<f64>,
    /// Linear feedback force, N.
    pub u_fb_n: Vec<f64>,
    /// Switching force, N.
    pub u_sw_n: Vec<f64>,
    /// Command, N.
    pub u_n: Vec<f64>,
}

impl Trace {
    /// Index of the first sample at or after `t_s`.
    pub fn index_at(&self, t_s: f64) -> usize {
        self.t_s.partition_point(|&t| t < t_s - 1e-12)
    }
}

/// Runs `n` samples of the closed loop. `setpoint(k)` gives the setpoint of sample k.
pub fn simulate<P: Plant, L: Law + ?Sized>(
    stage: &mut Stage<P>,
    law: &mut L,
    setpoint: impl FnMut(u64) -> Setpoint,
    n: usize,
) -> Trace {
    run(stage, law, setpoint, n, |s, u| s.apply(u))
}

/// [`simulate`] with every command reaching the plant `delay_s` after its sample
/// ([`Stage::apply_delayed`]): the loop as a real-time host with a fixed latency runs it.
pub fn simulate_delayed<P: DelayedInput, L: Law + ?Sized>(
    stage: &mut Stage<P>,
    law: &mut L,
    setpoint: impl FnMut(u64) -> Setpoint,
    n: usize,
    delay_s: f64,
) -> Trace {
    run(stage, law, setpoint, n, |s, u| s.apply_delayed(u, delay_s))
}

fn run<P: Plant, L: Law + ?Sized>(
    stage: &mut Stage<P>,
    law: &mut L,
    mut setpoint: impl FnMut(u64) -> Setpoint,
    n: usize,
    mut apply: impl FnMut(&mut Stage<P>, f64),
) -> Trace {
    let mut tr = Trace::default();
    for _ in 0..n {
        let m = stage.measure();
        let sp = setpoint(m.k);
        let out = law.step(&sp, m.measured_m);
        apply(stage, out.u_n);
        tr.t_s.push(m.t_s);
        tr.r_m.push(sp.position_m);
        tr.v_mps.push(sp.velocity_mps);
        tr.a_mps2.push(sp.accel_mps2);
        tr.y_m.push(m.position_m);
        tr.y_meas_m.push(m.measured_m);
        tr.e_m.push(out.error_m);
        tr.sliding.push(out.sliding);
        tr.u_ff_n.push(out.u_ff_n);
        tr.u_fb_n.push(out.u_fb_n);
        tr.u_sw_n.push(out.u_sw_n);
        tr.u_n.push(out.u_n);
    }
    tr
}
