//! The plant side of the I/O boundary: what any plant process (this emulator or a hardware
//! adapter) does on the services of an axis. The contract is written down in
//! `deploy/PLANT_CONTRACT.md`; this module is its one implementation, generic over the
//! [`Hardware`] it drives, so the emulator's own code (the model, noise, faults) sits behind
//! the same boundary a real amplifier and encoder would.
//!
//! Per cycle k:
//! 1. publish encoder sample k (the position now) on `servo/<axis>/encoder`;
//! 2. wait for the actuator command of cycle k on the `servo/<axis>/command` blackboard;
//! 3. apply its force for one period, k += 1, go to 1.
//!
//! A command flagged `SAFE` (the loop is not Enabled) goes to [`Hardware::apply_safe`].
//! Commands for another cycle are ignored. If the command of cycle k has not
//! arrived `command_timeout_cycles` periods after sample k was published, the plant gets its
//! safe input (zero force), k advances, and the adapter clocks itself on CLOCK_MONOTONIC at
//! the period, flagging each sample `NO_COMMAND`, until a command for the current cycle
//! arrives again.

use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use ipc_types::{ActuatorCommand, EncoderSample, command_flags, encoder_flags, monotonic_ns};

/// The physical side: an encoder to read and an actuator to drive, once per period.
pub trait Hardware {
    /// Reads the encoder: the position at the start of the current period, m.
    fn read_position_m(&mut self) -> f64;
    /// Drives `force_n` for the current period and moves on to the next one.
    fn apply_force_n(&mut self, force_n: f64);
    /// The period when no loop drives the axis: the daemon's safe command `force_n`, or no
    /// command at all (0). A stage with a brake holds still; without one, the force.
    fn apply_safe(&mut self, force_n: f64) {
        self.apply_force_n(force_n);
    }
}

/// What to do with a sample about to be published (fault injection; a hardware adapter
/// publishes every sample as it is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Publish {
    /// Publish it.
    Now(EncoderSample),
    /// Do not publish it.
    Drop,
    /// Publish it after this many µs.
    Late(EncoderSample, u64),
    /// Hang (publish nothing, read nothing) for this many µs, then publish it.
    Freeze(EncoderSample, u64),
}

/// Turns each sample into a [`Publish`] decision.
pub trait SampleFilter {
    /// The decision for `sample`.
    fn filter(&mut self, sample: EncoderSample) -> Publish;
}

/// Publishes every sample unchanged.
pub struct PassThrough;

impl SampleFilter for PassThrough {
    fn filter(&mut self, sample: EncoderSample) -> Publish {
        Publish::Now(sample)
    }
}

/// Timing of the adapter.
#[derive(Debug, Clone, Copy)]
pub struct Timing {
    /// The plant's period, ns.
    pub period_ns: u64,
    /// Periods without the current command before the plant gets zero force.
    pub command_timeout_cycles: u64,
    /// Busy-poll this long after publishing, ns.
    pub spin_ns: u64,
    /// Then sleep this long between polls, ns.
    pub sleep_ns: u64,
}

/// Counters of a run.
#[derive(Debug, Clone, Copy, Default)]
pub struct Counters {
    /// Samples published.
    pub samples: u64,
    /// Commands applied.
    pub commands: u64,
    /// Periods run on zero force because no command came.
    pub zero_force_periods: u64,
    /// Times the command stream stopped (entries into zero force).
    pub command_losses: u64,
}

/// Runs the contract until `stop` is set.
pub fn run<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    encoder: &Publisher<ipc::Service, EncoderSample, ()>,
    mut newest_command: impl FnMut() -> Option<ActuatorCommand>,
    timing: Timing,
    stop: &AtomicBool,
    mut on_event: impl FnMut(Event),
) -> Counters {
    let mut c = Counters::default();
    let mut k: u64 = 0;
    let mut applied = 0.0;
    let mut flags = 0;
    let timeout_ns = timing.period_ns * timing.command_timeout_cycles;
    let mut published_at = publish(hw, filter, encoder, k, applied, flags, &mut c);
    let mut deadline = published_at + timeout_ns;
    let mut zero_force = false;
    while !stop.load(Ordering::Relaxed) {
        // The newest command; only the one for this cycle is applied.
        let force = match newest_command() {
            Some(cmd) if cmd.cycle == k => {
                Some((cmd.force_n, cmd.flags & command_flags::SAFE != 0))
            }
            _ => None,
        };
        let now = monotonic_ns();
        if let Some((f, safe)) = force {
            if zero_force {
                on_event(Event::CommandsResumed { cycle: k });
                zero_force = false;
            }
            // A non-finite command never reaches the actuator.
            let f = if f.is_finite() { f } else { 0.0 };
            if safe {
                hw.apply_safe(f);
            } else {
                hw.apply_force_n(f);
            }
            c.commands += 1;
            applied = f;
            flags = 0;
        } else {
            if now < deadline {
                if now.saturating_sub(published_at) >= timing.spin_ns {
                    sleep_ns(timing.sleep_ns.min(deadline - now));
                } else {
                    std::hint::spin_loop();
                }
                continue;
            }
            if !zero_force {
                on_event(Event::CommandsLost { cycle: k });
                c.command_losses += 1;
                zero_force = true;
            }
            hw.apply_safe(0.0);
            c.zero_force_periods += 1;
            applied = 0.0;
            flags = encoder_flags::NO_COMMAND;
        }
        k += 1;
        published_at = publish(hw, filter, encoder, k, applied, flags, &mut c);
        if zero_force {
            // Clocked by the adapter itself: absolute deadlines, no drift; after a stall it
            // resynchronises instead of catching up.
            deadline += timing.period_ns;
            if published_at > deadline {
                deadline = published_at + timing.period_ns;
            }
        } else {
            deadline = published_at + timeout_ns;
        }
    }
    c
}

/// Something for the operator's log (the adapter itself never logs).
#[derive(Debug, Clone)]
pub enum Event {
    /// No command for the current cycle within the timeout: zero force from here.
    CommandsLost {
        /// The cycle that got no command.
        cycle: u64,
    },
    /// Commands arrive again.
    CommandsResumed {
        /// The first cycle that got one.
        cycle: u64,
    },
}

fn publish<H: Hardware, F: SampleFilter>(
    hw: &mut H,
    filter: &mut F,
    encoder: &Publisher<ipc::Service, EncoderSample, ()>,
    k: u64,
    applied: f64,
    flags: u32,
    c: &mut Counters,
) -> u64 {
    let sample = EncoderSample {
        cycle: k,
        timestamp_ns: monotonic_ns(),
        position_m: hw.read_position_m(),
        applied_force_n: applied,
        flags,
        reserved: 0,
    };
    let out = match filter.filter(sample) {
        Publish::Now(s) => Some(s),
        Publish::Drop => None,
        Publish::Late(s, us) => {
            sleep_ns(us * 1000);
            Some(s)
        }
        Publish::Freeze(s, us) => {
            sleep_ns(us * 1000);
            Some(s)
        }
    };
    if let Some(s) = out {
        if encoder.send_copy(s).is_ok() {
            c.samples += 1;
        }
    }
    monotonic_ns()
}

/// Sleeps `ns` on CLOCK_MONOTONIC.
pub fn sleep_ns(ns: u64) {
    let ts = libc::timespec {
        tv_sec: (ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: a relative sleep with a valid timespec; an interruption just ends it early.
    unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, 0, &ts, std::ptr::null_mut()) };
}
