//! The smallest plant side there is: a `Hardware` for one axis, run by `adapter::run` on the
//! axis's services, as a hardware adapter would be. Copy it, and put your I/O where the
//! comments say.
//!
//! Here the "hardware" is a frictionless 1 kg mass, so that the example runs anywhere:
//!
//! ```sh
//! target/release/servo-daemon --config deploy/config/wafer-ismc.servo.toml &
//! cargo run --release -p plant-emulator --example minimal_adapter -- wafer-x
//! ```

use std::time::Duration;

use ipc_types::{AxisPorts, services};
use plant_emulator::adapter::{
    self, CommandLink, EventThread, Hardware, Pace, PassThrough, Timing,
};

/// Your I/O: an encoder latched at each sync instant, an amplifier driven between them.
struct Mass {
    position_m: f64,
    velocity_mps: f64,
    /// The force and since when (the last `drive`), and the last latch.
    force_n: f64,
    since_ns: u64,
    last_latch_ns: Option<u64>,
}

impl Mass {
    /// Moves the mass under the current force from `since_ns` to `to_ns`.
    fn integrate(&mut self, to_ns: u64) {
        let dt = to_ns.saturating_sub(self.since_ns) as f64 * 1e-9;
        self.position_m += self.velocity_mps * dt + 0.5 * self.force_n * dt * dt;
        self.velocity_mps += self.force_n * dt;
        self.since_ns = to_ns;
    }
}

impl Hardware for Mass {
    fn latch_m(&mut self, t_ns: u64) -> f64 {
        // Real I/O: read the encoder latched at the sync instant `t_ns`.
        if self.last_latch_ns.replace(t_ns).is_some() {
            self.integrate(t_ns);
        }
        self.since_ns = t_ns;
        self.position_m
    }

    fn drive(&mut self, force_n: f64, at_ns: u64) {
        // Real I/O: write `force_n` to the amplifier now (`at_ns` is when it was commanded).
        self.integrate(at_ns);
        self.force_n = force_n;
    }
}

fn main() -> Result<(), String> {
    let axis = std::env::args().nth(1).unwrap_or_else(|| "wafer-x".into());
    let stop = servo_rt::signals::install();
    let node = services::node(&format!("minimal-adapter.{axis}")).map_err(|e| e.to_string())?;
    let ports = AxisPorts::new(&node, &axis);
    services::cleanup_and_count_alive("");
    let out = adapter::SampleOut::open(&ports).map_err(|e| e.to_string())?;
    let timing = Timing {
        period_ns: 200_000, // 5 kHz: the daemon's rate_hz
        command_timeout_cycles: 100,
        pace: Pace::Own,
    };
    let give_up = Duration::from_nanos(timing.period_ns * timing.command_timeout_cycles);
    let mut link = CommandLink::open(&ports, give_up).map_err(|e| e.to_string())?;
    // Your log of the contract's events, off the cycle (which must not log).
    let events = EventThread::spawn(stop, |ev| eprintln!("{ev:?}"));
    let mut mass = Mass {
        position_m: 0.0,
        velocity_mps: 0.0,
        force_n: 0.0,
        since_ns: 0,
        last_latch_ns: None,
    };
    let c = adapter::run_and_join(
        &mut mass,
        &mut PassThrough,
        &out,
        &mut link,
        timing,
        stop,
        events,
    )
    .map_err(|e| e.to_string())?;
    eprintln!(
        "minimal adapter: {} samples, {} commands ({} late)",
        c.samples, c.commands, c.late_commands
    );
    Ok(())
}
