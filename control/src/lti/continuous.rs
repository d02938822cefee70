use nalgebra::{DMatrix, DVector, RowDVector};

use super::{DiscreteSs, LtiError, matrix::logm};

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
        let e = augmented(&(&self.a * period_s), &(&self.b * period_s), 0.0).exp();
        DiscreteSs::new(
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, 1)).column(0).into_owned(),
            self.c.clone(),
            self.d,
            period_s,
        )
    }

    /// The continuous-time system whose zero-order-hold discretisation is `sys`: the inverse
    /// of [`Self::zoh`], from the principal logarithm of [[A, B], [0, 1]] (`d2c`). C and D are
    /// kept. Checked by re-exponentiating: exp of the logarithm must give back (A, B) to 1e-12
    /// of their norm, or the model has no continuous-time equivalent this can find.
    pub fn from_zoh(sys: &DiscreteSs) -> Result<Self, LtiError> {
        let n = sys.order();
        let m = augmented(&sys.a, &sys.b, 1.0);
        let l = logm(&m)?;
        let back = l.exp();
        let err = (&back - &m).lp_norm(1) / m.lp_norm(1);
        if err.is_nan() || err > 1e-12 {
            return Err(LtiError(format!(
                "no continuous-time equivalent: exp(log([[A, B], [0, 1]])) is off by {err:e}"
            )));
        }
        let t = sys.period_s;
        Self::new(
            l.view((0, 0), (n, n)) / t,
            l.view((0, n), (n, 1)).column(0) / t,
            sys.c.clone(),
            sys.d,
        )
    }
}

/// [[a, b], [0, corner]], the (n+1)-square matrix of a system and its held input.
pub(super) fn augmented(a: &DMatrix<f64>, b: &DVector<f64>, corner: f64) -> DMatrix<f64> {
    let n = a.nrows();
    let mut m = DMatrix::zeros(n + 1, n + 1);
    m.view_mut((0, 0), (n, n)).copy_from(a);
    m.view_mut((0, n), (n, 1)).copy_from(b);
    m[(n, n)] = corner;
    m
}
