//! The distributed clock of the ESC as far as a MainDevice's bring-up and cycle use it: a
//! local clock (ns since the fixture started, on the host's monotonic clock as an ESC's
//! oscillator), the system time it shows (local + offset 0x0920) and the SYNC0 unit
//! (activation 0x0981, start time 0x0990, cycle time 0x09A0). A start time already past at
//! activation gives no pulse, as on a real ESC until its clock wraps.

use std::time::Instant;

/// The clock and its SYNC0 unit.
pub struct DcClock {
    t0: Instant,
    /// The next SYNC0 pulse, local ns, and the cycle time, while SYNC0 runs.
    sync0: Option<(u64, u64)>,
    /// SYNC0 pulses so far.
    pub pulses: u64,
    /// Pulses seen later than their own period (the fixture was not awake): each still
    /// latched and stepped, as the hardware's pulse would have.
    pub late: u64,
}

impl DcClock {
    /// A clock starting now.
    pub fn new() -> Self {
        Self {
            t0: Instant::now(),
            sync0: None,
            pulses: 0,
            late: 0,
        }
    }

    /// Local time, ns.
    pub fn local_ns(&self) -> u64 {
        self.t0.elapsed().as_nanos() as u64
    }

    /// Starts SYNC0 every `cycle_ns` from system time `start` (`offset`: system − local);
    /// returns why not if it cannot.
    pub fn start_sync0(&mut self, start: u64, cycle_ns: u64, offset: u64) -> Result<(), String> {
        self.sync0 = None;
        if cycle_ns == 0 {
            return Err("SYNC0 cycle time 0".into());
        }
        let now = self.local_ns().wrapping_add(offset);
        if start <= now {
            return Err(format!(
                "SYNC0 start time {start} is {} ns in the past: no pulse",
                now - start
            ));
        }
        self.sync0 = Some((start.wrapping_sub(offset), cycle_ns));
        Ok(())
    }

    /// Stops SYNC0.
    pub fn stop_sync0(&mut self) {
        self.sync0 = None;
    }

    /// Whether SYNC0 runs (the drive then latches and applies its process data on it).
    pub fn sync0_running(&self) -> bool {
        self.sync0.is_some()
    }

    /// Takes the next pulse if it is due; `false` when none is.
    pub fn take_pulse(&mut self) -> bool {
        let now = self.local_ns();
        match &mut self.sync0 {
            Some((next, cycle)) if *next <= now => {
                if now - *next > *cycle {
                    self.late += 1;
                }
                *next += *cycle;
                self.pulses += 1;
                true
            }
            _ => false,
        }
    }

    /// µs to the next pulse (at most `cap_us`), for the wait on the socket.
    pub fn until_next_us(&self, cap_us: u64) -> u64 {
        match self.sync0 {
            Some((next, _)) => (next.saturating_sub(self.local_ns()) / 1000).min(cap_us),
            None => cap_us,
        }
    }
}
