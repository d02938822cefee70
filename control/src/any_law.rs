//! Choosing a law by configuration: a serde description of every law of this crate, and
//! one enum that runs whichever was chosen, without dynamic dispatch in the sample loop.

use serde::{Deserialize, Serialize};

use crate::ismc::{Derivative, GainsError, Ismc, IsmcGains, IsmcMode, IsmcParams};
use crate::law::{Law, LawOutput, Setpoint};
use crate::models::StageModelFile;

/// The configuration of an ISMC law (seed 000) on a stage model file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsmcSpec {
    /// PD, PID or SMC.
    pub mode: IsmcMode,
    /// κ, N.
    pub kappa: f64,
    /// ε, m/s.
    pub eps: f64,
    /// δ, samples of feedforward delay.
    #[serde(default = "default_ff_delay")]
    pub ff_delay: usize,
    /// The discrete derivative in σ.
    #[serde(default = "default_derivative")]
    pub derivative: Derivative,
}

fn default_ff_delay() -> usize {
    3
}

fn default_derivative() -> Derivative {
    Derivative::Backward
}

impl IsmcSpec {
    /// The law on the feedback controller, mass and sample time of `model`.
    pub fn build(&self, model: &StageModelFile) -> Result<Ismc, GainsError> {
        let cfb = model.controller_fixed().map_err(|e| GainsError(e.to_string()))?;
        let params = IsmcParams {
            cfb,
            mass_kg: model.mass_kg(),
            period_s: model.period_s(),
            ff_delay: self.ff_delay,
            mode: self.mode,
            derivative: self.derivative,
        };
        Ismc::new(params, IsmcGains::new(self.kappa, self.eps)?)
    }
}

/// Any law of this crate.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyLaw {
    /// Integral sliding mode control (seed 000).
    Ismc(Ismc),
}

impl AnyLaw {
    /// The ISMC gains, if this law has them.
    pub fn ismc_gains(&self) -> Option<IsmcGains> {
        match self {
            AnyLaw::Ismc(l) => Some(l.gains()),
        }
    }

    /// Sets the ISMC gains; refused for a law that has none.
    pub fn set_ismc_gains(&mut self, gains: IsmcGains) -> Result<(), GainsError> {
        match self {
            AnyLaw::Ismc(l) => {
                l.set_gains(gains);
                Ok(())
            }
        }
    }
}

impl Law for AnyLaw {
    #[inline]
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        match self {
            AnyLaw::Ismc(l) => l.step(setpoint, measured_m),
        }
    }

    fn reset(&mut self) {
        match self {
            AnyLaw::Ismc(l) => l.reset(),
        }
    }
}
