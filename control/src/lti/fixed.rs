use nalgebra::{RowSVector, SMatrix, SVector};

use super::{DiscreteSs, LtiError};

/// A discrete SISO system of known order `N`, for the sample loop: a step is a fixed-size
/// matrix-vector product and never allocates. The state lives with the caller, so the same
/// matrices can be shared and gains swapped without touching it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedSs<const N: usize> {
    /// State matrix.
    pub a: SMatrix<f64, N, N>,
    /// Input column.
    pub b: SVector<f64, N>,
    /// Output row.
    pub c: RowSVector<f64, N>,
    /// Feedthrough.
    pub d: f64,
}

impl<const N: usize> FixedSs<N> {
    /// y = C x + D u for the current state.
    #[inline]
    pub fn output(&self, x: &SVector<f64, N>, u: f64) -> f64 {
        self.c.dot(&x.transpose()) + self.d * u
    }

    /// x ← A x + B u.
    #[inline]
    pub fn advance(&self, x: &mut SVector<f64, N>, u: f64) {
        *x = self.a * *x + self.b * u;
    }

    /// One sample: the output for input `u`, then the state update.
    #[inline]
    pub fn step(&self, x: &mut SVector<f64, N>, u: f64) -> f64 {
        let y = self.output(x, u);
        self.advance(x, u);
        y
    }
}

impl<const N: usize> TryFrom<&DiscreteSs> for FixedSs<N> {
    type Error = LtiError;

    fn try_from(sys: &DiscreteSs) -> Result<Self, LtiError> {
        if sys.order() != N {
            return Err(LtiError(format!(
                "expected order {N}, the system has {}",
                sys.order()
            )));
        }
        Ok(Self {
            a: SMatrix::from_fn(|i, j| sys.a[(i, j)]),
            b: SVector::from_fn(|i, _| sys.b[i]),
            c: RowSVector::from_fn(|_, j| sys.c[j]),
            d: sys.d,
        })
    }
}
