//! The zero-order hold with a fractional input delay: what a real stage feels when the
//! command of sample k arrives d after the sampling instant t_k. The force of sample k − 1
//! stays applied until then, u_k from then until t_{k+1}:
//!
//! x_{k+1} = A x_k + Γ1(d) u_{k−1} + Γ0(d) u_k,
//! Γ0(d) = ∫_0^{T−d} e^{A_c s} ds B_c,  Γ1(d) = e^{A_c (T−d)} ∫_0^d e^{A_c s} ds B_c = B − Γ0(d),
//!
//! with (A_c, B_c) the continuous-time stage: from the model where it is continuous, by the
//! matrix logarithm of the sampled model otherwise ([`ContinuousSs::from_zoh`]). Γ0(0) = B and
//! Γ0(T) = 0, so d = 0 is the ordinary ZOH model and d = T a one-sample input delay.
//!
//! **Exact, not a grid.** [`DelayedZoh`] evaluates Γ0 exactly to rounding: it stores, at
//! 2^m + 1 nodes τ_j = j/2^m of the normalised time τ = (T − d)/T, the exact G(τ_j) =
//! ∫_0^{τ_j} e^{A_n s} ds b_n (A_n = A_c T, b_n = B_c T, from one matrix exponential each) and the
//! vectors e^{A_n τ_j} A_n^i b_n / (i+1)!, so that G(τ_j + r) = G(τ_j) + e^{A_n τ_j} G(r) is a
//! polynomial in r of [`TERMS`] terms, the truncation below 1e-17 of |G| because the nodes are
//! spaced so that ‖A_n‖/2^m ≤ 1/4. An interpolated grid would have to be very fine to reach the
//! 1e-9 the emulator is checked to (linear interpolation on 4096 points is off by ≈ 1e-8
//! relative here); this costs 2^m + 1 ≈ 33 nodes of [`TERMS`] + 1 vectors for the wafer stage
//! and, per step, one Horner polynomial of N-vectors: no allocation, no branch on d but the
//! node's index, the same time for every d, cheap enough at 20 kHz on a real-time thread.

use nalgebra::{DMatrix, DVector, RowDVector, SMatrix, SVector};

use super::continuous::augmented;
use super::{ContinuousSs, DiscreteSs, FixedSs, LtiError};

/// Terms of the polynomial between two nodes (enough for a truncation below 1e-17 when the
/// nodes are at most 1/(4‖A_n‖) apart: (1/4)^14/14! ≈ 4e-20).
pub const TERMS: usize = 13;

/// Most nodes the table may have (a model with a mode 2^14 times faster than its sampling is
/// refused: nothing sampled at that rate can feel it).
const MAX_NODES: usize = 1 << 16;

/// Γ0(d) and Γ1(d) of a sampled stage of order `N`, for every delay 0 ≤ d ≤ T, exactly (see
/// the module doc). Delays are fractions of the period, θ = d/T ∈ [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct DelayedZoh<const N: usize> {
    /// The model's B (= Γ0(0), taken as given so that θ = 0 is the model exactly).
    b: SVector<f64, N>,
    /// Intervals between nodes, a power of two.
    intervals: usize,
    /// Per node j: G(τ_j), then e^{A_n τ_j} A_n^i b_n / (i+1)! for i = 0..TERMS.
    table: Vec<SVector<f64, N>>,
}

impl<const N: usize> DelayedZoh<N> {
    /// From a sampled model alone, through its continuous-time equivalent (`d2c`).
    pub fn from_discrete(sys: &FixedSs<N>) -> Result<Self, LtiError> {
        // In normalised time (T = 1) the logarithm is A_n, b_n directly.
        let unit = DiscreteSs::new(
            DMatrix::from_fn(N, N, |i, j| sys.a[(i, j)]),
            DVector::from_fn(N, |i, _| sys.b[i]),
            RowDVector::from_fn(N, |_, j| sys.c[j]),
            sys.d,
            1.0,
        )?;
        let continuous = ContinuousSs::from_zoh(&unit)?;
        Self::from_generator(&generator(&continuous, 1.0), sys.b)
    }

    /// From the continuous-time stage, sampled at `period_s`; B is the exact ZOH one
    /// ([`ContinuousSs::zoh`]), so the sampled model this pairs with is that discretisation.
    pub fn from_continuous(sys: &ContinuousSs, period_s: f64) -> Result<Self, LtiError> {
        if sys.a.nrows() != N {
            return Err(LtiError(format!(
                "expected order {N}, the system has {}",
                sys.a.nrows()
            )));
        }
        let sampled = FixedSs::<N>::try_from(&sys.zoh(period_s)?)?;
        Self::from_generator(&generator(sys, period_s), sampled.b)
    }

    fn from_generator(l: &DMatrix<f64>, b: SVector<f64, N>) -> Result<Self, LtiError> {
        let a_n = l.view((0, 0), (N, N)).into_owned();
        let norm = a_n.lp_norm(1);
        if !norm.is_finite() {
            return Err(LtiError("non-finite continuous-time model".into()));
        }
        let intervals = ((4.0 * norm).ceil() as usize).max(16).next_power_of_two();
        if intervals > MAX_NODES {
            return Err(LtiError(format!(
                "a mode far faster than the sampling (‖A_c T‖ = {norm:e}): no delayed hold table"
            )));
        }
        // A_n^i b_n / (i+1)!, shared by every node.
        let mut powers = Vec::with_capacity(TERMS);
        let mut v = l.view((0, N), (N, 1)).column(0).into_owned();
        let mut factorial = 1.0;
        for i in 0..TERMS {
            factorial *= (i + 1) as f64;
            powers.push(&v / factorial);
            v = &a_n * v;
        }
        let to_fixed = |v: &DVector<f64>| SVector::<f64, N>::from_fn(|i, _| v[i]);
        let mut table = Vec::with_capacity((intervals + 1) * (TERMS + 1));
        for j in 0..=intervals {
            let (phi, g) = held_response(l, j as f64 / intervals as f64);
            // The ends exactly: nothing held yet at τ = 0, the model's B at τ = 1.
            let g = match j {
                0 => SVector::zeros(),
                _ if j == intervals => b,
                _ => to_fixed(&g),
            };
            table.push(g);
            table.extend(powers.iter().map(|p| to_fixed(&(&phi * p))));
        }
        Ok(Self {
            b,
            intervals,
            table,
        })
    }

    /// (Γ0, Γ1) for a command that arrives `delay_fraction` = d/T of a period after the
    /// sample (clamped to [0, 1]; NaN counts as 0).
    #[inline]
    pub fn input_columns(&self, delay_fraction: f64) -> (SVector<f64, N>, SVector<f64, N>) {
        let theta = if delay_fraction > 0.0 {
            delay_fraction.min(1.0)
        } else {
            0.0
        };
        let g0 = self.held_for(1.0 - theta);
        (g0, self.b - g0)
    }

    /// x ← A x + Γ1 u_{k−1} + Γ0 u_k, with A the sampled model's.
    #[inline]
    pub fn advance(
        &self,
        a: &SMatrix<f64, N, N>,
        x: &mut SVector<f64, N>,
        previous_u: f64,
        u: f64,
        delay_fraction: f64,
    ) {
        let (g0, g1) = self.input_columns(delay_fraction);
        *x = a * *x + g1 * previous_u + g0 * u;
    }

    /// G(τ) = ∫_0^τ e^{A_n s} ds b_n for τ ∈ [0, 1]: the node below τ and its polynomial.
    #[inline]
    fn held_for(&self, tau: f64) -> SVector<f64, N> {
        let scaled = tau * self.intervals as f64; // exact: a power of two
        let j = (scaled as usize).min(self.intervals);
        let r = tau - j as f64 / self.intervals as f64;
        let row = &self.table[j * (TERMS + 1)..(j + 1) * (TERMS + 1)];
        let mut acc = row[TERMS];
        for w in row[1..TERMS].iter().rev() {
            acc = w + acc * r;
        }
        row[0] + acc * r
    }
}

/// The normalised generator [[A_c T, B_c T], [0, 0]]: exp of it times τ holds the input
/// for τ·T.
fn generator(sys: &ContinuousSs, period_s: f64) -> DMatrix<f64> {
    augmented(&(&sys.a * period_s), &(&sys.b * period_s), 0.0)
}

/// (e^{A_n τ}, ∫_0^τ e^{A_n s} ds b_n) from one exponential of the generator.
fn held_response(l: &DMatrix<f64>, tau: f64) -> (DMatrix<f64>, DVector<f64>) {
    let n = l.nrows() - 1;
    let e = (l * tau).exp();
    (
        e.view((0, 0), (n, n)).into_owned(),
        e.view((0, n), (n, 1)).column(0).into_owned(),
    )
}

/// The sampled plant `sys` driven by a command that reaches it `delay_s` after each sample,
/// as one LTI system for analysis: state [x; u_{k−1}], x⁺ = A x + Γ1 u_{k−1} + Γ0 u,
/// y = C x + D u_{k−1} (at the sampling instant the previous command is still applied).
/// Γ is exact (one matrix exponential of the `d2c` model). At `delay_s` = 0 this is `sys`
/// itself, unchanged; otherwise 0 < d ≤ T.
pub fn with_input_delay(sys: &DiscreteSs, delay_s: f64) -> Result<DiscreteSs, LtiError> {
    let t = sys.period_s;
    if delay_s == 0.0 {
        return Ok(sys.clone());
    }
    if !(delay_s > 0.0 && delay_s <= t * (1.0 + 1e-12)) {
        return Err(LtiError(format!(
            "an input delay must lie in [0, {t}] s, got {delay_s}"
        )));
    }
    let n = sys.order();
    let l = generator(&ContinuousSs::from_zoh(sys)?, t);
    let g0 = if delay_s >= t {
        DVector::zeros(n)
    } else {
        held_response(&l, 1.0 - delay_s / t).1
    };
    let g1 = &sys.b - &g0;
    let a = augmented(&sys.a, &g1, 0.0);
    let mut b = DVector::zeros(n + 1);
    b.rows_mut(0, n).copy_from(&g0);
    b[n] = 1.0;
    let mut c = RowDVector::zeros(n + 1);
    c.columns_mut(0, n).copy_from(&sys.c);
    c[n] = sys.d;
    DiscreteSs::new(a, b, c, 0.0, t)
}
