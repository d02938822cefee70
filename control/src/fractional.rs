//! The fractional operator D^{ξ−1} of seed 002 (eq. 8): a Riemann–Liouville fractional
//! integral of order μ = 1 − ξ ∈ (0, 1) (eq. 52), in its Grünwald–Letnikov (GL) form
//!
//! ```text
//! I^μ x(t_n) ≈ h^μ Σ_{j=0..n} w_j x_{n−j},   w_0 = 1,   w_j = w_{j−1} (j − 1 + μ) / j,
//! ```
//!
//! with h the sample time. The weights decay like j^{μ−1}/Γ(μ) and never reach zero: GL has
//! full memory, and its exact evaluation costs O(n) per sample at sample n. Two forms:
//!
//! - [`FullMemoryGl`], the exact sum, the reference for tests (its cost and memory grow with
//!   the run, so it has no place in a real-time loop);
//! - [`StreamingGl`], O(1) per sample. The first [`GlDesign::exact_len`] weights are exact
//!   (a ring buffer of the newest inputs); the tail j ≥ M uses the exact integral form of the
//!   weights,
//!
//!   ```text
//!   w_j = (sin πμ / π) ∫_0^1 t^j t^{μ−1} (1 − t)^{−μ} dt       (B(j+μ, 1−μ) / (Γ(μ)Γ(1−μ)))
//!   ```
//!
//!   a positive mixture of geometric sequences t^j. With t = exp(−e^u) the integrand is
//!   smooth and decays at both ends, and the trapezoid rule in u converges geometrically
//!   in 1/Δu: ŵ_j = Σ_k c_k λ_k^j, all c_k > 0 and λ_k ∈ (0, 1). Each term is one
//!   first-order recursion S_k ← λ_k S_k + x_{n−M} fed by the sample leaving the buffer.
//!
//! The bound. If |ŵ_j − w_j| ≤ ε w_j for every M ≤ j ≤ N (ŵ_j = w_j below M), then for
//! every input and every n ≤ N
//!
//! ```text
//! |ŷ_n − y_n| = h^μ |Σ_{j=M..n} (ŵ_j − w_j) x_{n−j}| ≤ ε · h^μ Σ_j w_j |x_{n−j}| = ε · GL[|x|](n),
//! ```
//!
//! i.e. relative error ≤ ε against full-memory GL for an input of one sign, and ≤ ε against
//! the GL of |x| for any input. The default design has ε ≤ 1e-6 up to N = 10⁹ samples
//! (28 h at 10 kHz), checked weight by weight in the tests over 10⁶ samples (100 s at 10 kHz).
//! Beyond N the slowest exponentials make the memory fade faster than j^{μ−1}: the
//! approximation forgets the far past instead of drifting.

crate::error::message_error!(
    /// A fractional order or sample time that cannot be used.
    FractionalError
);

fn check(order: f64, period_s: f64) -> Result<(), FractionalError> {
    if !(order > 0.0 && order < 1.0) {
        return Err(FractionalError(format!(
            "integral order must be in (0, 1), got {order}"
        )));
    }
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(FractionalError(format!(
            "sample time must be positive, got {period_s}"
        )));
    }
    Ok(())
}

/// The first `n` GL weights of the fractional integral of order `order` (μ): w_0 = 1,
/// w_j = w_{j−1} (j − 1 + μ)/j. The recursion loses about one rounding error per step, so
/// w_j is good to ~j·1e-16 relative.
pub fn gl_weights(order: f64, n: usize) -> Vec<f64> {
    let mut w = Vec::with_capacity(n);
    let mut wj = 1.0;
    for j in 0..n {
        if j > 0 {
            wj *= (j as f64 - 1.0 + order) / j as f64;
        }
        w.push(wj);
    }
    w
}

/// The exact full-memory GL fractional integral: the reference the streaming form is
/// measured against. Memory and cost per sample grow with the run.
#[derive(Debug, Clone, PartialEq)]
pub struct FullMemoryGl {
    order: f64,
    scale: f64,
    weights: Vec<f64>,
    history: Vec<f64>,
}

impl FullMemoryGl {
    /// The integral of order `order` ∈ (0, 1) at sample time `period_s`, at rest.
    pub fn new(order: f64, period_s: f64) -> Result<Self, FractionalError> {
        check(order, period_s)?;
        Ok(Self {
            order,
            scale: period_s.powf(order),
            weights: vec![1.0],
            history: Vec::new(),
        })
    }

    /// Takes x_n and returns h^μ Σ_{j≤n} w_j x_{n−j}.
    pub fn step(&mut self, x: f64) -> f64 {
        self.history.push(x);
        let n = self.history.len();
        while self.weights.len() < n {
            let j = self.weights.len() as f64;
            let last = self.weights[self.weights.len() - 1];
            self.weights.push(last * (j - 1.0 + self.order) / j);
        }
        let sum: f64 = self
            .history
            .iter()
            .rev()
            .zip(&self.weights)
            .map(|(x, w)| x * w)
            .sum();
        self.scale * sum
    }

    /// Appends `past` to the history without evaluating any output, so a benchmark or a
    /// test can stand at sample 10⁶ without paying the O(n²) of getting there.
    pub fn preload(&mut self, past: &[f64]) {
        self.history.extend_from_slice(past);
    }

    /// Drops the history back to its first `samples` inputs, so a benchmark can time the
    /// step at one fixed run length over and over.
    pub fn rewind(&mut self, samples: usize) {
        self.history.truncate(samples);
    }

    /// Forgets the past.
    pub fn reset(&mut self) {
        self.history.clear();
    }
}

/// How a [`StreamingGl`] is built: the exact head, the horizon and the tolerance of the
/// exponential tail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GlDesign {
    /// M: weights w_0..w_{M−1} are used exactly (the cost of the head is M multiply-adds).
    pub exact_len: usize,
    /// N: the relative weight error bound holds for every j ≤ N, samples.
    pub horizon_samples: f64,
    /// Relative tolerance the quadrature is sized for (the test proves the achieved bound).
    pub tolerance: f64,
}

impl Default for GlDesign {
    /// M = 32, N = 10⁹, sized for 1e-7 so that 1e-6 holds with margin.
    fn default() -> Self {
        Self {
            exact_len: 32,
            horizon_samples: 1e9,
            tolerance: 1e-7,
        }
    }
}

/// The GL fractional integral at O(1) cost and memory per sample: exact head, tail as a
/// sum of decaying exponentials (see the module docs for the scheme and the bound). All
/// buffers are sized at construction; `step` never allocates.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamingGl {
    scale: f64,
    head: Vec<f64>,
    ring: Vec<f64>,
    /// Index of the newest sample in `ring`.
    newest: usize,
    lambda: Vec<f64>,
    /// c_k λ_k^M: the weight of term k at lag M.
    coef: Vec<f64>,
    state: Vec<f64>,
}

impl StreamingGl {
    /// The default design ([`GlDesign::default`]).
    pub fn new(order: f64, period_s: f64) -> Result<Self, FractionalError> {
        Self::with_design(order, period_s, GlDesign::default())
    }

    /// A streaming integral of order `order` ∈ (0, 1) at `period_s` with an explicit design.
    pub fn with_design(
        order: f64,
        period_s: f64,
        design: GlDesign,
    ) -> Result<Self, FractionalError> {
        check(order, period_s)?;
        let GlDesign {
            exact_len: m,
            horizon_samples: n,
            tolerance: tol,
        } = design;
        if m < 2 {
            return Err(FractionalError(format!(
                "exact head must hold at least 2 weights, got {m}"
            )));
        }
        if !(n.is_finite() && n > m as f64) {
            return Err(FractionalError(format!(
                "horizon must exceed the exact head, got {n}"
            )));
        }
        if !(tol > 0.0 && tol < 0.1) {
            return Err(FractionalError(format!(
                "tolerance must be in (0, 0.1), got {tol}"
            )));
        }
        let mu = order;
        let log_tol = tol.ln();
        // Fastest term needed: e^{−M x} below tolerance at the first tail lag.
        let u_max = (-log_tol / m as f64).ln();
        // Slowest term needed: the mass below x_min, ~x_min^{1−μ}/(1−μ), below tolerance
        // relative to w_N ~ N^{μ−1}.
        let u_min = (log_tol + (1.0 - mu).ln()) / (1.0 - mu) - n.ln();
        // Trapezoid error ~ exp(−π²/Δu) (the integrand is analytic for |Im u| < π/2).
        let du = std::f64::consts::PI.powi(2) / (-log_tol + 4.0);
        let terms = ((u_max - u_min) / du).ceil() as usize + 1;
        let prefactor = (std::f64::consts::PI * mu).sin() / std::f64::consts::PI * du;
        let (mut lambda, mut coef) = (Vec::with_capacity(terms), Vec::with_capacity(terms));
        for k in 0..terms {
            let x = (u_max - k as f64 * du).exp();
            let c = prefactor * x * (-mu * x).exp() * (-(-x).exp_m1()).powf(-mu);
            let l = (-x).exp();
            lambda.push(l);
            coef.push(c * l.powi(m as i32));
        }
        Ok(Self {
            scale: period_s.powf(mu),
            head: gl_weights(mu, m),
            ring: vec![0.0; m],
            newest: 0,
            lambda,
            coef,
            state: vec![0.0; terms],
        })
    }

    /// Number of exponential terms in the tail.
    pub fn tail_terms(&self) -> usize {
        self.lambda.len()
    }

    /// The effective weights ŵ_0..ŵ_{n−1} this operator applies (exact head, exponential
    /// tail), for proving the bound against [`gl_weights`] without a full-memory run.
    pub fn effective_weights(&self, n: usize) -> Vec<f64> {
        let m = self.head.len();
        let mut w: Vec<f64> = self.head.iter().copied().take(n).collect();
        let mut power = self.coef.clone();
        for _ in m..n {
            w.push(power.iter().sum());
            for (p, l) in power.iter_mut().zip(&self.lambda) {
                *p *= l;
            }
        }
        w
    }

    /// Takes x_n and returns ŷ_n ≈ h^μ Σ_{j≤n} w_j x_{n−j}.
    #[inline]
    pub fn step(&mut self, x: f64) -> f64 {
        let m = self.ring.len();
        // The slot after the newest holds x_{n−M}: it leaves the exact head and enters the tail.
        let slot = (self.newest + 1) % m;
        let leaving = self.ring[slot];
        self.ring[slot] = x;
        self.newest = slot;
        let mut tail = 0.0;
        for ((s, l), c) in self.state.iter_mut().zip(&self.lambda).zip(&self.coef) {
            *s = l * *s + leaving;
            tail += c * *s;
        }
        // ring[newest − j] holds x_{n−j}; split the circular walk in two straight runs.
        let (newer, older) = self.ring.split_at(slot + 1);
        let head_sum: f64 = newer
            .iter()
            .rev()
            .chain(older.iter().rev())
            .zip(&self.head)
            .map(|(x, w)| x * w)
            .sum();
        self.scale * (head_sum + tail)
    }

    /// Forgets the past.
    pub fn reset(&mut self) {
        self.ring.fill(0.0);
        self.state.fill(0.0);
        self.newest = 0;
    }
}
