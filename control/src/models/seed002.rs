//! Seed 002 (Kuang, Sun, Gao, Tomizuka): the linear-motor stage G(s) = K/(s(s + Tv)), the
//! scan of Fig. 6, the step disturbance and the printed controller gains, from
//! `control/models/seed002-linear-motor.json`.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, RowDVector};
use serde::Deserialize;

use super::ModelError;
use crate::any_law::LawSpec;
use crate::lti::{ContinuousSs, FixedSs};
use crate::scan::ScanSpec;
use crate::sta::NominalPlant;
use crate::stage::{DelayedInputPlant, LinearPlant};

/// The shipped seed-002 model file.
pub const SEED002_JSON: &str = include_str!("../../models/seed002-linear-motor.json");

/// The step input disturbance of Fig. 6.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct StepDisturbance {
    /// Switched on when the reference first passes this position, m.
    pub at_position_m: f64,
    /// Added to the plant input, V.
    pub input_v: f64,
}

/// The sliding-surface study of Fig. 4.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Fig4 {
    /// k1 as printed.
    pub k1: f64,
    /// k2 as printed.
    pub k2: f64,
    /// ξ.
    pub xi: f64,
    /// a.
    pub a: f64,
    /// The value s is held at, m/s.
    pub s: f64,
    /// Length of the study, s.
    pub duration_s: f64,
}

/// The seed-002 model file.
#[derive(Debug, Clone, Deserialize)]
pub struct Seed002 {
    /// The true plant: v̇ = −Tv v + K u.
    pub plant: NominalPlant,
    /// The model the laws use.
    pub nominal: NominalPlant,
    /// The scan of Fig. 6.
    pub scan: ScanSpec,
    /// The step disturbance of Fig. 6.
    pub step_disturbance: StepDisturbance,
    /// The gains of Fig. 6 (Section 4.A.3), by controller name.
    pub fig6_printed: BTreeMap<String, LawSpec>,
    /// The gains of Table I (Fig. 5), by controller name.
    pub table1_printed: BTreeMap<String, LawSpec>,
    /// The study of Fig. 4.
    pub fig4: Fig4,
}

/// The shipped seed-002 model.
pub fn seed002() -> Seed002 {
    Seed002::from_json(SEED002_JSON).expect("the shipped seed-002 model file is valid")
}

impl Seed002 {
    /// Parses a model file; the gains are checked by building every law.
    pub fn from_json(text: &str) -> Result<Self, ModelError> {
        let file: Self =
            serde_json::from_str(text).map_err(|e| ModelError(format!("seed-002 file: {e}")))?;
        for (name, spec) in file.fig6_printed.iter().chain(&file.table1_printed) {
            spec.build(1e-4, None)
                .map_err(|e| ModelError(format!("{name}: {e}")))?;
        }
        file.plant_fixed(1e-4)?;
        Ok(file)
    }

    /// G(s) = K/(s(s + Tv)) with state (position m, velocity m/s), continuous time.
    pub fn continuous(&self) -> Result<ContinuousSs, ModelError> {
        let NominalPlant { k, tv } = self.plant;
        ContinuousSs::new(
            DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, -tv]),
            DVector::from_column_slice(&[0.0, k]),
            RowDVector::from_row_slice(&[1.0, 0.0]),
            0.0,
        )
        .map_err(|e| ModelError(format!("seed-002 plant: {e}")))
    }

    /// G(s), exactly discretised (zero-order hold) at `period_s`.
    pub fn plant_fixed(&self, period_s: f64) -> Result<FixedSs<2>, ModelError> {
        self.continuous()?
            .zoh(period_s)
            .and_then(|sys| FixedSs::try_from(&sys))
            .map_err(|e| ModelError(format!("seed-002 plant: {e}")))
    }

    /// The plant at rest, for a [`crate::stage::Stage`].
    pub fn plant(&self, period_s: f64) -> Result<LinearPlant<2>, ModelError> {
        self.plant_fixed(period_s).map(LinearPlant::new)
    }

    /// The plant at rest, able to take a command that arrives inside the period
    /// ([`crate::stage::Stage::apply_delayed`]), from G(s) itself; as sampled it is
    /// [`Self::plant`] bit for bit.
    pub fn delayed_plant(&self, period_s: f64) -> Result<DelayedInputPlant<2>, ModelError> {
        DelayedInputPlant::from_continuous(&self.continuous()?, period_s)
            .map_err(|e| ModelError(format!("seed-002 plant: {e}")))
    }
}
