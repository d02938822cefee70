//! Choosing a law by configuration: a serde description of every law of this crate, and
//! one enum that runs whichever was chosen, without dynamic dispatch in the sample loop.

use serde::{Deserialize, Serialize};

use crate::ismc::{Derivative, GainsError, Ismc, IsmcGains, IsmcMode, IsmcParams};
use crate::law::{Law, LawOutput, Setpoint};
use crate::models::StageModelFile;
use crate::sta::{
    AccelGain, NominalPlant, StaParams, SuperTwisting, SurfaceParams, Switching, Vgpid, VgpidParams,
};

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

/// BDF2 by default: with the plain backward difference the loop inside the boundary layer
/// is unstable above κ/ε ≈ 18.6e3 N·s/m on the seed-000 models, below the paper's own
/// κ/ε = 2e4 of Fig. 6; BDF2 moves the limit to ≈ 23.1e3 ([`crate::ismc::stability`]; a
/// command 35 µs late brings it below 2e4 again).
fn default_derivative() -> Derivative {
    Derivative::Bdf2
}

impl IsmcSpec {
    /// The law on the feedback controller, mass and sample time of `model`.
    pub fn build(&self, model: &StageModelFile) -> Result<Ismc, GainsError> {
        let cfb = model
            .controller_fixed()
            .map_err(|e| GainsError(e.to_string()))?;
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

/// CGSTA (seed 002, Section 4): linear surface s = ė + k2 e, Φ1 = |s|^{1/2} sgn s, constant
/// gains, feedforward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CgstaSpec {
    /// k2 of the linear surface, 1/s.
    pub k2: f64,
    /// h1, constant.
    pub h1: f64,
    /// h2, constant.
    pub h2: f64,
    /// The model u_eq inverts.
    #[serde(default)]
    pub nominal: NominalPlant,
}

/// LVGSTA (the VGSTA of seed 002): linear surface, Φ1 = |s|^{1/2} sgn s + h3 s, gains
/// scheduled on |r̈|, feedforward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LvgstaSpec {
    /// k2 of the linear surface, 1/s.
    pub k2: f64,
    /// h1(|r̈|).
    pub h1: AccelGain,
    /// h2(|r̈|).
    pub h2: AccelGain,
    /// h3, the linear term of Φ1.
    pub h3: f64,
    /// The model u_eq inverts.
    #[serde(default)]
    pub nominal: NominalPlant,
}

/// FCGSTA: fractional surface s = ė + k1 D^{ξ−1}[e] + k2 e, Φ1 = |s|^{1/2} sgn s + h3 s,
/// constant gains, feedforward.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FcgstaSpec {
    /// k1, weight of the fractional term.
    pub k1: f64,
    /// k2, 1/s.
    pub k2: f64,
    /// ξ ∈ (0, 1).
    pub xi: f64,
    /// h1, constant.
    pub h1: f64,
    /// h2, constant.
    pub h2: f64,
    /// h3, the linear term of Φ1.
    pub h3: f64,
    /// The model u_eq inverts.
    #[serde(default)]
    pub nominal: NominalPlant,
}

/// PFVSTA (eqs. 8-14) and, without the r̈ feedforward, IFVSTA: the proposed surface, Φ1 of
/// (11, 13), gains scheduled on |r̈|.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PfvstaSpec {
    /// k1, weight of the fractional term.
    pub k1: f64,
    /// k2, weight of the power term.
    pub k2: f64,
    /// ξ ∈ (0, 1).
    pub xi: f64,
    /// a ∈ (0, 1].
    pub a: f64,
    /// h1(|r̈|).
    pub h1: AccelGain,
    /// h2(|r̈|).
    pub h2: AccelGain,
    /// The model u_eq inverts.
    #[serde(default)]
    pub nominal: NominalPlant,
}

/// The configuration of any law of this crate, tagged by `law` (in TOML: `law = "pfvsta"`
/// beside the law's own keys).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "law", rename_all = "lowercase")]
pub enum LawSpec {
    /// ISMC of seed 000; built on the seed-000 stage model file.
    Ismc(IsmcSpec),
    /// CGSTA of seed 002.
    Cgsta(CgstaSpec),
    /// LVGSTA of seed 002.
    Lvgsta(LvgstaSpec),
    /// FCGSTA of seed 002.
    Fcgsta(FcgstaSpec),
    /// PFVSTA of seed 002.
    Pfvsta(PfvstaSpec),
    /// IFVSTA of seed 002: PFVSTA without the feedforward.
    Ifvsta(PfvstaSpec),
    /// VGPID of seed 002.
    Vgpid(VgpidParams),
}

impl LawSpec {
    /// The short name (the `law` tag in upper case, as the paper writes it).
    pub fn name(&self) -> &'static str {
        match self {
            LawSpec::Ismc(_) => "ISMC",
            LawSpec::Cgsta(_) => "CGSTA",
            LawSpec::Lvgsta(_) => "LVGSTA",
            LawSpec::Fcgsta(_) => "FCGSTA",
            LawSpec::Pfvsta(_) => "PFVSTA",
            LawSpec::Ifvsta(_) => "IFVSTA",
            LawSpec::Vgpid(_) => "VGPID",
        }
    }

    /// The law at sample time `period_s`. ISMC runs on the controller of `stage_model`
    /// (required, and its sample time must be `period_s`); the seed-002 laws need none.
    pub fn build(
        &self,
        period_s: f64,
        stage_model: Option<&StageModelFile>,
    ) -> Result<AnyLaw, GainsError> {
        let sta = |nominal, surface, switching, h1, h2, feedforward| {
            SuperTwisting::new(StaParams {
                nominal,
                surface,
                switching,
                h1,
                h2,
                feedforward,
                period_s,
            })
            .map(AnyLaw::Sta)
        };
        let classic = |h3| Switching::Classic { h3 };
        match *self {
            LawSpec::Ismc(spec) => {
                let model = stage_model
                    .ok_or_else(|| GainsError("ISMC needs the stage model file".into()))?;
                if (model.period_s() - period_s).abs() > 1e-12 * period_s {
                    return Err(GainsError(format!(
                        "ISMC controller is sampled at {} s, the loop at {period_s} s",
                        model.period_s()
                    )));
                }
                spec.build(model).map(AnyLaw::Ismc)
            }
            LawSpec::Cgsta(s) => sta(
                s.nominal,
                SurfaceParams::linear(s.k2),
                classic(0.0),
                AccelGain::constant(s.h1),
                AccelGain::constant(s.h2),
                true,
            ),
            LawSpec::Lvgsta(s) => sta(
                s.nominal,
                SurfaceParams::linear(s.k2),
                classic(s.h3),
                s.h1,
                s.h2,
                true,
            ),
            LawSpec::Fcgsta(s) => sta(
                s.nominal,
                SurfaceParams {
                    k1: s.k1,
                    k2: s.k2,
                    xi: s.xi,
                    a: 1.0,
                },
                classic(s.h3),
                AccelGain::constant(s.h1),
                AccelGain::constant(s.h2),
                true,
            ),
            LawSpec::Pfvsta(s) | LawSpec::Ifvsta(s) => sta(
                s.nominal,
                SurfaceParams {
                    k1: s.k1,
                    k2: s.k2,
                    xi: s.xi,
                    a: s.a,
                },
                Switching::Proposed,
                s.h1,
                s.h2,
                matches!(self, LawSpec::Pfvsta(_)),
            ),
            LawSpec::Vgpid(p) => Vgpid::new(p, period_s).map(AnyLaw::Vgpid),
        }
    }
}

/// Any law of this crate.
// Held by value in the real-time loop: a box would put the law behind a pointer for the
// sake of the small variants.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum AnyLaw {
    /// Integral sliding mode control (seed 000).
    Ismc(Ismc),
    /// A super-twisting law of seed 002 (CGSTA, LVGSTA, FCGSTA, PFVSTA, IFVSTA).
    Sta(SuperTwisting),
    /// The variable-gain PID of seed 002.
    Vgpid(Vgpid),
}

impl AnyLaw {
    /// The ISMC gains, if this law has them.
    pub fn ismc_gains(&self) -> Option<IsmcGains> {
        match self {
            AnyLaw::Ismc(l) => Some(l.gains()),
            AnyLaw::Sta(_) | AnyLaw::Vgpid(_) => None,
        }
    }
}

impl Law for AnyLaw {
    #[inline]
    fn step(&mut self, setpoint: &Setpoint, measured_m: f64) -> LawOutput {
        match self {
            AnyLaw::Ismc(l) => l.step(setpoint, measured_m),
            AnyLaw::Sta(l) => l.step(setpoint, measured_m),
            AnyLaw::Vgpid(l) => l.step(setpoint, measured_m),
        }
    }

    fn reset(&mut self) {
        match self {
            AnyLaw::Ismc(l) => l.reset(),
            AnyLaw::Sta(l) => l.reset(),
            AnyLaw::Vgpid(l) => l.reset(),
        }
    }
}
