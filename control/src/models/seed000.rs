//! Seed 000 (Heertjes & Vardar): the wafer stage P (eq. 2) and the loop-shaped feedback
//! controller C_fb (eq. 22) at 5 kHz, in the repaired form of `shared/models/seed000.md`:
//! the printed companion matrices have unstable roots, so the file carries physically
//! structured models fitted to every printed digit, as second-order sections and as the
//! block-triangular cascade state space they imply.

use nalgebra::{DMatrix, DVector, RowDVector};
use serde::Deserialize;

use super::ModelError;
use crate::lti::{DiscreteSs, FixedSs};
use crate::stage::DelayedInputPlant;

/// The shipped seed-000 model file.
pub const SEED000_JSON: &str = include_str!("../../models/seed000-wafer-stage.json");

/// One state-space block of the model file.
#[derive(Debug, Clone, Deserialize)]
pub struct StateSpaceData {
    /// Rows of A.
    #[serde(rename = "A")]
    pub a: Vec<Vec<f64>>,
    /// B as a list.
    #[serde(rename = "B")]
    pub b: Vec<f64>,
    /// C as a list.
    #[serde(rename = "C")]
    pub c: Vec<f64>,
    /// Feedthrough.
    #[serde(rename = "D")]
    pub d: f64,
}

#[derive(Debug, Clone, Deserialize)]
struct SystemData {
    sos: Vec<[f64; 6]>,
    cascade_ss: StateSpaceData,
}

#[derive(Debug, Clone, Deserialize)]
struct Derived {
    m_kg: f64,
    kp: f64,
    kv: f64,
}

/// A stage model file: plant and feedback controller at one sample time.
#[derive(Debug, Clone, Deserialize)]
pub struct StageModelFile {
    #[serde(rename = "dT_s")]
    period_s: f64,
    plant: SystemData,
    controller: SystemData,
    derived: Derived,
}

/// The shipped seed-000 models.
pub fn seed000() -> StageModelFile {
    StageModelFile::from_json(SEED000_JSON).expect("the shipped seed-000 model file is valid")
}

impl StageModelFile {
    /// Parses and checks a model file.
    pub fn from_json(text: &str) -> Result<Self, ModelError> {
        let file: Self =
            serde_json::from_str(text).map_err(|e| ModelError(format!("model file: {e}")))?;
        if !(file.period_s.is_finite() && file.period_s > 0.0) {
            return Err(ModelError(format!(
                "dT_s must be positive, got {}",
                file.period_s
            )));
        }
        for (name, sys) in [("plant", &file.plant), ("controller", &file.controller)] {
            sys.cascade_ss
                .to_discrete(file.period_s)
                .map_err(|e| ModelError(format!("{name}.cascade_ss: {e}")))?;
        }
        if !(file.derived.m_kg.is_finite() && file.derived.m_kg > 0.0) {
            return Err(ModelError(format!(
                "derived.m_kg must be positive, got {}",
                file.derived.m_kg
            )));
        }
        Ok(file)
    }

    /// Sample time ΔT in seconds.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The plant P: force in N to position in m.
    pub fn plant(&self) -> DiscreteSs {
        self.plant
            .cascade_ss
            .to_discrete(self.period_s)
            .expect("checked at load")
    }

    /// The plant as its second-order sections.
    pub fn plant_sos(&self) -> DiscreteSs {
        DiscreteSs::from_sos(&self.plant.sos, self.period_s).expect("finite sections")
    }

    /// The feedback controller C_fb: error in m to force in N.
    pub fn controller(&self) -> DiscreteSs {
        self.controller
            .cascade_ss
            .to_discrete(self.period_s)
            .expect("checked at load")
    }

    /// The controller as its second-order sections.
    pub fn controller_sos(&self) -> DiscreteSs {
        DiscreteSs::from_sos(&self.controller.sos, self.period_s).expect("finite sections")
    }

    /// The controller's second-order sections, rows [b0, b1, b2, a0, a1, a2].
    pub fn controller_sections(&self) -> &[[f64; 6]] {
        &self.controller.sos
    }

    /// The plant for the sample loop.
    pub fn plant_fixed(&self) -> Result<FixedSs<8>, ModelError> {
        FixedSs::try_from(&self.plant()).map_err(|e| ModelError(format!("plant: {e}")))
    }

    /// The plant for the sample loop, able to take a command that arrives inside the period
    /// ([`crate::stage::Stage::apply_delayed`]): the file gives P sampled only, so the stage
    /// between samples is its continuous-time equivalent (`d2c`,
    /// [`crate::lti::ContinuousSs::from_zoh`]).
    pub fn delayed_plant(&self) -> Result<DelayedInputPlant<8>, ModelError> {
        DelayedInputPlant::new(self.plant_fixed()?).map_err(|e| ModelError(format!("plant: {e}")))
    }

    /// The controller for the sample loop.
    pub fn controller_fixed(&self) -> Result<FixedSs<8>, ModelError> {
        FixedSs::try_from(&self.controller()).map_err(|e| ModelError(format!("controller: {e}")))
    }

    /// The mass m the file was fitted with, kg (the rigid-body mass of P).
    pub fn mass_kg(&self) -> f64 {
        self.derived.m_kg
    }

    /// The PD gains (k_p in N/m, k_v in N·s/m) the controller was built from.
    pub fn pd_gains(&self) -> (f64, f64) {
        (self.derived.kp, self.derived.kv)
    }
}

impl StateSpaceData {
    /// The block as a discrete system at `period_s`.
    pub fn to_discrete(&self, period_s: f64) -> Result<DiscreteSs, crate::lti::LtiError> {
        let n = self.a.len();
        if self.a.iter().any(|row| row.len() != n) {
            return Err(crate::lti::LtiError("A is not square".into()));
        }
        let values = [
            self.a.iter().flatten().copied().collect::<Vec<_>>(),
            self.b.clone(),
            self.c.clone(),
        ];
        if values
            .iter()
            .flatten()
            .chain([&self.d])
            .any(|v| !v.is_finite())
        {
            return Err(crate::lti::LtiError("non-finite entry".into()));
        }
        DiscreteSs::new(
            DMatrix::from_row_iterator(n, n, self.a.iter().flatten().copied()),
            DVector::from_vec(self.b.clone()),
            RowDVector::from_vec(self.c.clone()),
            self.d,
            period_s,
        )
    }
}
