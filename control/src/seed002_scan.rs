//! The scanning experiment of seed 002, Fig. 6: a law on the linear-motor stage following
//! the forth-and-back scan, with measurement noise and the step input disturbance, and
//! the measures of Figs. 11-12 per phase.
//!
//! The error measured is the true tracking error e = p − r of the paper (plant position
//! minus reference), not the noisy measured one, so the noise floor does not hide the
//! differences between laws.

use serde::Serialize;

use crate::law::Law;
use crate::models::{ModelError, Seed002};
use crate::profile::{Profile, ProfileError};
use crate::scan::{ErrorStats, ScanPhase, ScanProfile, ValidScan};
use crate::sim::{Trace, simulate};
use crate::stage::{Disturbance, Stage, StageConfig, Step};

/// The run conditions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScanExperiment {
    /// ΔT, s.
    pub period_s: f64,
    /// Standard deviation of the white measurement noise, m.
    pub noise_std_m: f64,
    /// Seed of the noise (the same for every law, so they see the same noise).
    pub noise_seed: u64,
    /// Whether the step input disturbance is applied.
    pub step_disturbance: bool,
}

crate::error::message_error!(
    /// Why an experiment cannot run.
    ExperimentError
);

impl From<ModelError> for ExperimentError {
    fn from(e: ModelError) -> Self {
        Self(e.to_string())
    }
}

impl From<ProfileError> for ExperimentError {
    fn from(e: ProfileError) -> Self {
        Self(e.to_string())
    }
}

/// One law's run and its measures.
#[derive(Debug, Clone)]
pub struct ScanRun {
    /// Every signal, one entry per sample.
    pub trace: Trace,
    /// The reference.
    pub profile: ScanProfile,
    /// When the step disturbance came on, s (None without it).
    pub step_at_s: Option<f64>,
}

impl ScanExperiment {
    /// Runs `law` through the scan of `model` for the whole profile.
    pub fn run<L: Law + ?Sized>(
        &self,
        model: &Seed002,
        law: &mut L,
    ) -> Result<ScanRun, ExperimentError> {
        let profile = ScanProfile::new(model.scan)?;
        let n = (profile.total_s() / self.period_s).round() as usize;
        let step_at_s = self.step_disturbance.then(|| {
            let at = model.step_disturbance.at_position_m;
            (0..n)
                .map(|k| k as f64 * self.period_s)
                .find(|&t| profile.sample(t).position_m >= at)
                .unwrap_or(f64::INFINITY)
        });
        let force_n = step_at_s.map_or(Step::default(), |at_s| Step {
            at_s,
            value: model.step_disturbance.input_v,
        });
        let config = StageConfig {
            disturbance: Disturbance {
                force_n,
                ..Disturbance::default()
            },
            noise_std_m: self.noise_std_m,
            noise_seed: self.noise_seed,
            ..StageConfig::default()
        };
        let mut stage = Stage::new(model.plant(self.period_s)?, self.period_s, config);
        law.reset();
        let trace = simulate(
            &mut stage,
            law,
            |k| profile.sample(k as f64 * self.period_s),
            n,
        );
        Ok(ScanRun {
            trace,
            profile,
            step_at_s,
        })
    }
}

impl ScanRun {
    /// e = p − r, m, per sample.
    pub fn error_m(&self) -> impl Iterator<Item = f64> + '_ {
        self.trace
            .y_m
            .iter()
            .zip(&self.trace.r_m)
            .map(|(y, r)| y - r)
    }

    /// RMS and MAX of e over the samples of `phase`.
    pub fn phase_stats(&self, phase: ScanPhase) -> ErrorStats {
        let phases = self.trace.t_s.iter().map(|&t| self.profile.phase(t));
        ErrorStats::of(
            self.error_m()
                .zip(phases)
                .filter(|&(_, p)| p == phase)
                .map(|(e, _)| e),
        )
    }

    /// e_s and t_p/t_s of each of the two scans (see [`ValidScan`]).
    pub fn valid_scans(&self, valid_fraction: f64, band_m: f64) -> [ValidScan; 2] {
        let errors: Vec<f64> = self.error_m().collect();
        self.profile.scan_intervals().map(|(from, to)| {
            let (i, j) = (self.trace.index_at(from), self.trace.index_at(to));
            ValidScan::of(&errors[i..j], valid_fraction, band_m)
        })
    }

    /// RMS and MAX of e over the `window_s` after the step disturbance came on (zero
    /// without it): how far the step pushes the stage off the scan.
    pub fn after_step_stats(&self, window_s: f64) -> ErrorStats {
        let Some(at) = self.step_at_s else {
            return ErrorStats::default();
        };
        let (i, j) = (self.trace.index_at(at), self.trace.index_at(at + window_s));
        ErrorStats::of(self.error_m().skip(i).take(j - i))
    }

    /// RMS of the command over the run, V.
    pub fn u_rms(&self) -> f64 {
        ErrorStats::of(self.trace.u_n.iter().copied()).rms_m
    }

    /// RMS of the sample-to-sample change of the command, V: chattering at the sample rate
    /// shows here first.
    pub fn du_rms(&self) -> f64 {
        ErrorStats::of(self.trace.u_n.windows(2).map(|w| w[1] - w[0])).rms_m
    }

    /// Whether the run stayed bounded (|e| < 1 m and finite everywhere).
    pub fn is_bounded(&self) -> bool {
        self.error_m().all(|e| e.abs() < 1.0)
    }
}
