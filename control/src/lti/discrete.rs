use nalgebra::{Complex, DMatrix, DVector, RowDVector};

use super::LtiError;

/// A discrete-time SISO system x⁺ = A x + B u, y = C x + D u, sample time `period_s`.
///
/// Heap-backed so that compositions of any order can be formed and analysed; convert to
/// [`super::FixedSs`] to run it in a loop.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteSs {
    /// State matrix.
    pub a: DMatrix<f64>,
    /// Input column.
    pub b: DVector<f64>,
    /// Output row.
    pub c: RowDVector<f64>,
    /// Feedthrough.
    pub d: f64,
    /// Sample time in seconds.
    pub period_s: f64,
}

impl DiscreteSs {
    /// Builds a system, checking that the matrices fit together.
    pub fn new(
        a: DMatrix<f64>,
        b: DVector<f64>,
        c: RowDVector<f64>,
        d: f64,
        period_s: f64,
    ) -> Result<Self, LtiError> {
        super::check_sizes(&a, b.len(), c.len())?;
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(LtiError(format!(
                "sample time must be positive, got {period_s}"
            )));
        }
        Ok(Self {
            a,
            b,
            c,
            d,
            period_s,
        })
    }

    /// A static gain (no states).
    pub fn gain(k: f64, period_s: f64) -> Self {
        Self {
            a: DMatrix::zeros(0, 0),
            b: DVector::zeros(0),
            c: RowDVector::zeros(0),
            d: k,
            period_s,
        }
    }

    /// `(b0 z² + b1 z + b2) / (z² + a1 z + a2)` as a two-state system (a0 normalised to 1).
    pub fn biquad(sec: [f64; 6], period_s: f64) -> Result<Self, LtiError> {
        let [b0, b1, b2, a0, a1, a2] = sec;
        if a0 == 0.0 {
            return Err(LtiError("second-order section with a0 = 0".into()));
        }
        let (b0, b1, b2, a1, a2) = (b0 / a0, b1 / a0, b2 / a0, a1 / a0, a2 / a0);
        // Controllable canonical form of (b1 - b0 a1) z + (b2 - b0 a2) over the denominator, plus b0.
        Self::new(
            DMatrix::from_row_slice(2, 2, &[-a1, -a2, 1.0, 0.0]),
            DVector::from_column_slice(&[1.0, 0.0]),
            RowDVector::from_row_slice(&[b1 - b0 * a1, b2 - b0 * a2]),
            b0,
            period_s,
        )
    }

    /// A cascade of second-order sections, first row applied first.
    pub fn from_sos(sections: &[[f64; 6]], period_s: f64) -> Result<Self, LtiError> {
        let mut sys = Self::gain(1.0, period_s);
        for sec in sections {
            sys = Self::biquad(*sec, period_s)?.series(&sys)?;
        }
        Ok(sys)
    }

    /// A pure delay of `n` samples, z⁻ⁿ.
    pub fn delay(n: usize, period_s: f64) -> Self {
        if n == 0 {
            return Self::gain(1.0, period_s);
        }
        let mut a = DMatrix::zeros(n, n);
        for i in 1..n {
            a[(i, i - 1)] = 1.0;
        }
        let mut b = DVector::zeros(n);
        b[0] = 1.0;
        let mut c = RowDVector::zeros(n);
        c[n - 1] = 1.0;
        Self {
            a,
            b,
            c,
            d: 0.0,
            period_s,
        }
    }

    /// Number of states.
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    fn same_rate(&self, other: &Self) -> Result<(), LtiError> {
        let rel = (self.period_s - other.period_s).abs() / self.period_s;
        if rel > 1e-12 {
            return Err(LtiError(format!(
                "sample times differ: {} s and {} s",
                self.period_s, other.period_s
            )));
        }
        Ok(())
    }

    /// `self ∘ first`: the output of `first` drives `self` (transfer function self·first).
    pub fn series(&self, first: &Self) -> Result<Self, LtiError> {
        self.same_rate(first)?;
        let (n1, n2) = (first.order(), self.order());
        let n = n1 + n2;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (n1, n1)).copy_from(&first.a);
        a.view_mut((n1, n1), (n2, n2)).copy_from(&self.a);
        a.view_mut((n1, 0), (n2, n1))
            .copy_from(&(&self.b * &first.c));
        let mut b = DVector::zeros(n);
        b.rows_mut(0, n1).copy_from(&first.b);
        b.rows_mut(n1, n2).copy_from(&(&self.b * first.d));
        let mut c = RowDVector::zeros(n);
        c.columns_mut(0, n1).copy_from(&(&first.c * self.d));
        c.columns_mut(n1, n2).copy_from(&self.c);
        Ok(Self {
            a,
            b,
            c,
            d: self.d * first.d,
            period_s: self.period_s,
        })
    }

    /// `self + other`, both driven by the same input (transfer function self + other).
    pub fn parallel(&self, other: &Self) -> Result<Self, LtiError> {
        self.same_rate(other)?;
        let (n1, n2) = (self.order(), other.order());
        let n = n1 + n2;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (n1, n1)).copy_from(&self.a);
        a.view_mut((n1, n1), (n2, n2)).copy_from(&other.a);
        let mut b = DVector::zeros(n);
        b.rows_mut(0, n1).copy_from(&self.b);
        b.rows_mut(n1, n2).copy_from(&other.b);
        let mut c = RowDVector::zeros(n);
        c.columns_mut(0, n1).copy_from(&self.c);
        c.columns_mut(n1, n2).copy_from(&other.c);
        Ok(Self {
            a,
            b,
            c,
            d: self.d + other.d,
            period_s: self.period_s,
        })
    }

    /// The system scaled by `k` at its output.
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            c: &self.c * k,
            d: self.d * k,
            ..self.clone()
        }
    }

    /// Negative feedback of `self` (forward path) around `back`: y = self·(r − back·y),
    /// the transfer function self / (1 + back·self).
    pub fn feedback(&self, back: &Self) -> Result<Self, LtiError> {
        self.same_rate(back)?;
        let den = 1.0 + self.d * back.d;
        if den.abs() < 1e-12 {
            return Err(LtiError(
                "feedback loop is not well posed (1 + D·Db = 0)".into(),
            ));
        }
        let (n1, n2) = (self.order(), back.order());
        let n = n1 + n2;
        // y = (C1 x1 − D1 Cb xb + D1 r) / den, and the input u = r − Cb xb − Db y.
        let s = 1.0 / den;
        let y_x1 = &self.c * s;
        let y_xb = &back.c * (-self.d * s);
        let y_r = self.d * s;
        let u_x1 = &y_x1 * (-back.d);
        let u_xb = &back.c * (-1.0) - &y_xb * back.d;
        let u_r = 1.0 - back.d * y_r;
        let mut a = DMatrix::zeros(n, n);
        a.view_mut((0, 0), (n1, n1))
            .copy_from(&(&self.a + &self.b * &u_x1));
        a.view_mut((0, n1), (n1, n2)).copy_from(&(&self.b * &u_xb));
        a.view_mut((n1, 0), (n2, n1)).copy_from(&(&back.b * &y_x1));
        a.view_mut((n1, n1), (n2, n2))
            .copy_from(&(&back.a + &back.b * &y_xb));
        let mut b = DVector::zeros(n);
        b.rows_mut(0, n1).copy_from(&(&self.b * u_r));
        b.rows_mut(n1, n2).copy_from(&(&back.b * y_r));
        let mut c = RowDVector::zeros(n);
        c.columns_mut(0, n1).copy_from(&y_x1);
        c.columns_mut(n1, n2).copy_from(&y_xb);
        Ok(Self {
            a,
            b,
            c,
            d: y_r,
            period_s: self.period_s,
        })
    }

    /// Eigenvalues of A, computed from A balanced ([`super::matrix::balance`]): a realisation
    /// with entries from 1e-13 to 1e4 (the seed-000 loop) otherwise loses digits in them.
    pub fn poles(&self) -> Vec<Complex<f64>> {
        if self.order() == 0 {
            return Vec::new();
        }
        let (balanced, _) = super::matrix::balance(&self.a);
        balanced.complex_eigenvalues().iter().copied().collect()
    }

    /// Largest pole magnitude.
    pub fn spectral_radius(&self) -> f64 {
        self.poles().iter().map(|p| p.norm()).fold(0.0, f64::max)
    }

    /// Asymptotically stable: every pole strictly inside the unit circle.
    pub fn is_stable(&self) -> bool {
        self.spectral_radius() < 1.0
    }

    /// H(z) = C (zI − A)⁻¹ B + D at an arbitrary complex z.
    pub fn eval(&self, z: Complex<f64>) -> Complex<f64> {
        let n = self.order();
        let d = Complex::new(self.d, 0.0);
        if n == 0 {
            return d;
        }
        let m = DMatrix::<Complex<f64>>::from_fn(n, n, |i, j| {
            let diag = if i == j { z } else { Complex::new(0.0, 0.0) };
            diag - Complex::new(self.a[(i, j)], 0.0)
        });
        let b = DVector::<Complex<f64>>::from_fn(n, |i, _| Complex::new(self.b[i], 0.0));
        match m.lu().solve(&b) {
            Some(x) => (0..n).map(|i| x[i] * self.c[i]).sum::<Complex<f64>>() + d,
            None => Complex::new(f64::INFINITY, 0.0),
        }
    }

    /// The frequency response H(e^{jωT}) at the given frequencies in Hz.
    pub fn freq_response(&self, freqs_hz: &[f64]) -> Vec<Complex<f64>> {
        freqs_hz
            .iter()
            .map(|f| {
                let w = 2.0 * std::f64::consts::PI * f * self.period_s;
                self.eval(Complex::new(w.cos(), w.sin()))
            })
            .collect()
    }

    /// The first `n` Markov parameters: the impulse response h[0] = D, h[k] = C A^{k−1} B.
    pub fn impulse_response(&self, n: usize) -> Vec<f64> {
        let mut out = Vec::with_capacity(n);
        if n == 0 {
            return out;
        }
        out.push(self.d);
        let mut x = self.b.clone();
        for _ in 1..n {
            out.push((&self.c * &x)[0]);
            x = &self.a * x;
        }
        out
    }
}
