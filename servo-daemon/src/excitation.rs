//! Identification excitation (issue 16): a multisine added to the command, for
//! `tuner-client identify`.
//!
//! Requests come through the control service ([`ipc_types::RequestKind::Identify`]), not a
//! service of their own: starting an excitation is a state change of the loop like a move or
//! a scan (Enabled, at rest, one at a time, refused when faulted) and its answer is the same
//! accepted/refused, message and start cycle; a service of its own would repeat those rules
//! and add ports to every peer.
//!
//! The control plane checks the request against the config's envelope ([`ExcitationSection`]),
//! builds the period's table (`control::ident::Multisine`, which allocates) and writes it into
//! the [`ExcitationTable`] preallocated at start-up; only then does the request enter the
//! loop's mailbox. The loop reads one entry per cycle from that table: no allocation, no lock.
//! The table is never written while the loop may read it ([`ExcitationTable::busy`]).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use control::ident::multisine::MAX_PERIOD_SAMPLES;
use control::ident::{Multisine, MultisineSpec, Phases};
use ipc_types::{ExcitationRequest, ExcitationSignal, Refusal};
use serde::Deserialize;

/// `[excitation]` of the daemon's config: the envelope of identification excitations.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExcitationSection {
    /// Largest peak force of an excitation, N (0, the default: no excitation is allowed).
    #[serde(default)]
    pub max_peak_n: f64,
    /// Most periods one excitation may play.
    #[serde(default = "default_max_periods")]
    pub max_periods: u32,
}

impl Default for ExcitationSection {
    fn default() -> Self {
        Self {
            max_peak_n: 0.0,
            max_periods: default_max_periods(),
        }
    }
}

fn default_max_periods() -> u32 {
    256
}

impl ExcitationSection {
    /// Checks the section against the command limit: (key, reason) of the first bad value.
    pub fn check(&self, command_limit_n: f64) -> Result<(), (&'static str, String)> {
        if !(self.max_peak_n.is_finite() && self.max_peak_n >= 0.0) {
            return Err((
                "excitation.max_peak_n",
                format!("must be finite and >= 0, got {}", self.max_peak_n),
            ));
        }
        if self.max_peak_n > command_limit_n {
            return Err((
                "excitation.max_peak_n",
                format!(
                    "{} N is above the command limit limits.command_n = {command_limit_n} N",
                    self.max_peak_n
                ),
            ));
        }
        if self.max_periods == 0 {
            return Err(("excitation.max_periods", "must be at least 1".into()));
        }
        Ok(())
    }

    /// Validates a request and builds its multisine (allocates: the control plane's thread).
    pub fn build(&self, req: &ExcitationRequest, period_s: f64) -> Result<Multisine, String> {
        if self.max_peak_n == 0.0 {
            return Err(
                "refused: this daemon allows no excitation (its config has no [excitation] max_peak_n)"
                    .into(),
            );
        }
        if !(req.peak_n.is_finite() && req.peak_n <= self.max_peak_n) {
            return Err(format!(
                "refused: amplitude {} N exceeds the envelope's {} N ([excitation] max_peak_n)",
                req.peak_n, self.max_peak_n
            ));
        }
        if req.periods < 2 || req.periods > self.max_periods {
            return Err(format!(
                "refused: {} periods; the envelope allows 2 to {}",
                req.periods, self.max_periods
            ));
        }
        let phases = match ExcitationSignal::try_from(req.signal) {
            Ok(ExcitationSignal::Multisine) => Phases::Random,
            Ok(ExcitationSignal::Sweep) => Phases::Sweep,
            Err(e) => return Err(format!("refused: {e}")),
        };
        Multisine::new(
            MultisineSpec {
                period_samples: req.period_samples as usize,
                f_lo_hz: req.f_lo_hz,
                f_hi_hz: req.f_hi_hz,
                peak_n: req.peak_n,
                phases,
                seed: req.seed,
            },
            period_s,
        )
        .map_err(|e| format!("refused: {e}"))
    }
}

/// One period of the excitation, shared by the control plane (writer) and the loop (reader).
pub struct ExcitationTable {
    values: Box<[AtomicU64]>,
    busy: AtomicBool,
}

impl ExcitationTable {
    /// A table for periods up to `capacity` samples (allocated now, once).
    pub fn new(capacity: usize) -> Self {
        Self {
            values: (0..capacity).map(|_| AtomicU64::new(0)).collect(),
            busy: AtomicBool::new(false),
        }
    }

    /// The table of the longest period `control::ident` builds.
    pub fn full() -> Self {
        Self::new(MAX_PERIOD_SAMPLES)
    }

    /// Writes a period; refused while the loop plays one or if it does not fit.
    pub fn write(&self, period: &[f64]) -> Result<(), (Refusal, String)> {
        if self.busy() {
            return Err((Refusal::Busy, "refused: an excitation is running".into()));
        }
        if period.len() > self.values.len() {
            return Err((
                Refusal::Unreachable,
                format!(
                    "refused: a period of {} samples does not fit the daemon's table of {}",
                    period.len(),
                    self.values.len()
                ),
            ));
        }
        for (slot, v) in self.values.iter().zip(period) {
            slot.store(v.to_bits(), Ordering::Relaxed);
        }
        Ok(())
    }

    /// Entry `i` of the period (the loop; no allocation).
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        self.values
            .get(i)
            .map_or(0.0, |v| f64::from_bits(v.load(Ordering::Relaxed)))
    }

    /// Whether the loop may be reading it: set by the loop when it takes an excitation,
    /// cleared when the excitation ends (played out, disabled, faulted).
    pub fn busy(&self) -> bool {
        self.busy.load(Ordering::Acquire)
    }

    /// The loop marks the table in use (or free).
    pub fn set_busy(&self, busy: bool) {
        self.busy.store(busy, Ordering::Release);
    }

    /// The longest period it holds.
    pub fn capacity(&self) -> usize {
        self.values.len()
    }
}

/// An excitation the loop is playing: from `start_cycle`, `periods` periods of `period`
/// samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Playing {
    /// First cycle.
    pub start_cycle: u64,
    /// Samples per period.
    pub period: u64,
    /// One past the last cycle.
    pub end_cycle: u64,
}

impl Playing {
    /// The index into the period of `cycle`, if the excitation covers it.
    #[inline]
    pub fn index(&self, cycle: u64) -> Option<usize> {
        (cycle >= self.start_cycle && cycle < self.end_cycle)
            .then(|| ((cycle - self.start_cycle) % self.period) as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req() -> ExcitationRequest {
        ExcitationRequest {
            f_lo_hz: 4.0,
            f_hi_hz: 1500.0,
            peak_n: 20.0,
            seed: 1,
            period_samples: 2500,
            periods: 10,
            ..ExcitationRequest::default()
        }
    }

    #[test]
    fn requests_past_the_envelope_are_refused_with_the_reason() {
        let env = ExcitationSection {
            max_peak_n: 30.0,
            max_periods: 64,
        };
        assert!(env.build(&req(), 2e-4).is_ok());
        let e = env
            .build(
                &ExcitationRequest {
                    peak_n: 31.0,
                    ..req()
                },
                2e-4,
            )
            .unwrap_err();
        assert!(e.contains("exceeds the envelope"), "{e}");
        let e = env
            .build(
                &ExcitationRequest {
                    periods: 65,
                    ..req()
                },
                2e-4,
            )
            .unwrap_err();
        assert!(e.contains("periods"), "{e}");
        let e = env
            .build(
                &ExcitationRequest {
                    f_hi_hz: 3000.0,
                    ..req()
                },
                2e-4,
            )
            .unwrap_err();
        assert!(e.contains("Nyquist"), "{e}");
        let e = env
            .build(&ExcitationRequest { signal: 7, ..req() }, 2e-4)
            .unwrap_err();
        assert!(e.contains("unknown ExcitationSignal value 7"), "{e}");
        let sweep = ExcitationRequest {
            signal: ExcitationSignal::Sweep as u32,
            ..req()
        };
        let built = env.build(&sweep, 2e-4).expect("a sweep");
        assert_eq!(built.spec().phases, Phases::Sweep);
        let e = ExcitationSection::default()
            .build(&req(), 2e-4)
            .unwrap_err();
        assert!(e.contains("allows no excitation"), "{e}");
    }

    #[test]
    fn table_is_not_written_while_busy() {
        let t = ExcitationTable::new(4);
        t.write(&[1.0, 2.0]).expect("free");
        assert_eq!(t.get(1), 2.0);
        t.set_busy(true);
        assert!(t.write(&[3.0]).is_err());
        assert!(t.write(&[0.0; 5]).is_err());
        t.set_busy(false);
        assert!(t.write(&[0.0; 5]).is_err(), "too long");
    }

    #[test]
    fn playing_covers_whole_periods_from_its_start() {
        let p = Playing {
            start_cycle: 10,
            period: 3,
            end_cycle: 16,
        };
        let got: Vec<Option<usize>> = (9..17).map(|k| p.index(k)).collect();
        assert_eq!(
            got,
            [
                None,
                Some(0),
                Some(1),
                Some(2),
                Some(0),
                Some(1),
                Some(2),
                None
            ]
        );
    }
}
