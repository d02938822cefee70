use nalgebra::{DMatrix, DVector, RowDVector};

use super::{DiscreteSs, LtiError};

/// A continuous-time SISO system ẋ = A x + B u, y = C x + D u.
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousSs {
    /// State matrix.
    pub a: DMatrix<f64>,
    /// Input column.
    pub b: DVector<f64>,
    /// Output row.
    pub c: RowDVector<f64>,
    /// Feedthrough.
    pub d: f64,
}

impl ContinuousSs {
    /// Builds a system, checking that the matrices fit together.
    pub fn new(
        a: DMatrix<f64>,
        b: DVector<f64>,
        c: RowDVector<f64>,
        d: f64,
    ) -> Result<Self, LtiError> {
        super::check_sizes(&a, b.len(), c.len())?;
        Ok(Self { a, b, c, d })
    }

    /// Zero-order-hold discretisation: the exact sampled system for an input held
    /// constant over each period, from exp([[A, B], [0, 0]]·T).
    pub fn zoh(&self, period_s: f64) -> Result<DiscreteSs, LtiError> {
        let n = self.a.nrows();
        let mut m = DMatrix::zeros(n + 1, n + 1);
        m.view_mut((0, 0), (n, n)).copy_from(&(&self.a * period_s));
        m.view_mut((0, n), (n, 1)).copy_from(&(&self.b * period_s));
        let e = m.exp();
        DiscreteSs::new(
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, 1)).column(0).into_owned(),
            self.c.clone(),
            self.d,
            period_s,
        )
    }
}
