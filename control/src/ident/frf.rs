//! The closed-loop FRF estimator (see [`crate::ident`] for why it is unbiased under closed-loop
//! noise): per excited line, the DFT of each period of r, u and y after the transient,
//! averaged; Ŝ = Ū/R, Ŝ_P = Ȳ/R, P̂ = Ŝ_P/Ŝ = Ȳ/Ū; the variances from period to period.

use nalgebra::Complex;

use super::IdentError;

/// Periods at the start of an excitation that the estimate leaves out: the loop's transient
/// from switching the excitation on. One period of 0.5 s is seven time constants of the
/// slowest closed-loop mode of the seed-000 ISMC loop (m ε / κ ≈ 70 ms at κ = 40, ε = 0.02).
pub const TRANSIENT_PERIODS: usize = 1;

/// The measured frequency responses, one entry per excited line.
#[derive(Debug, Clone, PartialEq)]
pub struct Frf {
    /// N, samples per period.
    pub period_samples: usize,
    /// ΔT, s.
    pub sample_period_s: f64,
    /// Periods averaged (after the transient).
    pub periods: usize,
    /// The excited DFT lines k.
    pub lines: Vec<usize>,
    /// Their frequencies k/(N ΔT), Hz.
    pub f_hz: Vec<f64>,
    /// Sensitivity Ŝ = Ū/R (excitation to total plant input).
    pub s: Vec<Complex<f64>>,
    /// Process sensitivity Ŝ_P = Ȳ/R (excitation to measured position), m/N.
    pub sp: Vec<Complex<f64>>,
    /// Plant P̂ = Ŝ_P/Ŝ, m/N.
    pub p: Vec<Complex<f64>>,
    /// Standard deviation of P̂ (of the average, from the period-to-period scatter), m/N.
    pub p_std: Vec<f64>,
    /// Period-to-period variance of a line of U (DFT scaled to amplitude, N²).
    pub var_u: Vec<f64>,
    /// Period-to-period variance of a line of Y (DFT scaled to amplitude, m²).
    pub var_y: Vec<f64>,
    /// Coherence γ² of the plant estimate: the lower of r→u and r→y,
    /// γ²_ry = |Σ_p R* Y_p|² / (Σ_p |R|² Σ_p |Y_p|²) = |Ȳ|² / mean_p |Y_p|².
    pub coherence: Vec<f64>,
}

/// The smallest N for which `r` repeats itself bit for bit (r[t + N] = r[t] over the whole
/// record), if it holds at least two periods; `None` otherwise.
pub fn find_period(r: &[f64]) -> Option<usize> {
    (1..=r.len() / 2)
        .find(|&n| r.len() % n == 0 && (n..r.len()).all(|t| r[t].to_bits() == r[t - n].to_bits()))
}

/// The DFT lines 0 < k < N/2 that carry the excitation of one period (above 1e-9 of the
/// largest line): the multisine's band, read back from the signal itself.
pub fn excited_lines(one_period: &[f64]) -> Vec<usize> {
    let n = one_period.len();
    let tw = Twiddles::new(n);
    let amps: Vec<f64> = (1..n.div_ceil(2))
        .map(|k| tw.dft(one_period, k).norm())
        .collect();
    let max = amps.iter().fold(0.0f64, |m, a| m.max(*a));
    (1..n.div_ceil(2))
        .filter(|k| max > 0.0 && amps[k - 1] > 1e-9 * max)
        .collect()
}

struct Twiddles {
    cos: Vec<f64>,
    sin: Vec<f64>,
}

impl Twiddles {
    fn new(n: usize) -> Self {
        let w = 2.0 * std::f64::consts::PI / n as f64;
        Self {
            cos: (0..n).map(|j| (w * j as f64).cos()).collect(),
            sin: (0..n).map(|j| (w * j as f64).sin()).collect(),
        }
    }

    /// X_k = Σ_t x_t e^{−j2πkt/N} over one period, with the index k·t reduced mod N exactly.
    fn dft(&self, x: &[f64], k: usize) -> Complex<f64> {
        let n = self.cos.len();
        let (mut re, mut im) = (0.0, 0.0);
        let mut j = 0usize;
        for &v in x {
            re += v * self.cos[j];
            im -= v * self.sin[j];
            j += k;
            if j >= n {
                j -= n;
            }
        }
        Complex::new(re, im)
    }
}

/// Estimates S, S_P and P from a record that starts at the first sample of an excitation
/// period: `r` the excitation added to the command, `u` the total command (what the plant
/// gets), `y` the measured position, equally long. The first `skip_periods` periods are left
/// out; at least two must remain (the variance needs two). `lines` are the excited DFT lines
/// of a period of `period_samples`.
pub fn estimate_frf(
    r: &[f64],
    u: &[f64],
    y: &[f64],
    period_samples: usize,
    lines: &[usize],
    skip_periods: usize,
    sample_period_s: f64,
) -> Result<Frf, IdentError> {
    let n = period_samples;
    if r.len() != u.len() || r.len() != y.len() {
        return Err(IdentError(format!(
            "r, u and y differ in length: {}, {}, {}",
            r.len(),
            u.len(),
            y.len()
        )));
    }
    if n < 4 {
        return Err(IdentError(format!("a period of {n} samples is too short")));
    }
    let total = r.len() / n;
    if total < skip_periods + 2 {
        return Err(IdentError(format!(
            "{total} whole periods of {n} samples recorded; the estimate needs {} \
             ({skip_periods} transient + 2)",
            skip_periods + 2
        )));
    }
    if let Some(&k) = lines.iter().find(|&&k| k == 0 || 2 * k >= n) {
        return Err(IdentError(format!(
            "line {k} is not between DC and Nyquist of a {n}-sample period"
        )));
    }
    let used = total - skip_periods;
    let tw = Twiddles::new(n);
    let scale = 2.0 / n as f64; // a cosine of amplitude a gives |X_k| = a
    let df = 1.0 / (n as f64 * sample_period_s);
    let mut out = Frf {
        period_samples: n,
        sample_period_s,
        periods: used,
        lines: lines.to_vec(),
        f_hz: lines.iter().map(|&k| k as f64 * df).collect(),
        s: Vec::with_capacity(lines.len()),
        sp: Vec::with_capacity(lines.len()),
        p: Vec::with_capacity(lines.len()),
        p_std: Vec::with_capacity(lines.len()),
        var_u: Vec::with_capacity(lines.len()),
        var_y: Vec::with_capacity(lines.len()),
        coherence: Vec::with_capacity(lines.len()),
    };
    let mut us = vec![Complex::new(0.0, 0.0); used];
    let mut ys = vec![Complex::new(0.0, 0.0); used];
    for &k in lines {
        let mut r_sum = Complex::new(0.0, 0.0);
        for p in 0..used {
            let span = (skip_periods + p) * n..(skip_periods + p + 1) * n;
            r_sum += tw.dft(&r[span.clone()], k) * scale;
            us[p] = tw.dft(&u[span.clone()], k) * scale;
            ys[p] = tw.dft(&y[span], k) * scale;
        }
        let m = used as f64;
        let r_bar = r_sum / m;
        let u_bar = us.iter().sum::<Complex<f64>>() / m;
        let y_bar = ys.iter().sum::<Complex<f64>>() / m;
        let var_u = us.iter().map(|x| (x - u_bar).norm_sqr()).sum::<f64>() / (m - 1.0);
        let var_y = ys.iter().map(|x| (x - y_bar).norm_sqr()).sum::<f64>() / (m - 1.0);
        let cov_yu = ys
            .iter()
            .zip(&us)
            .map(|(y, u)| (y - y_bar) * (u - u_bar).conj())
            .sum::<Complex<f64>>()
            / (m - 1.0);
        let p_hat = y_bar / u_bar;
        // var(Ȳ − P Ū) / |Ū|², to first order in the noise: the variance of P̂.
        let var_p = (var_y + p_hat.norm_sqr() * var_u - 2.0 * (p_hat.conj() * cov_yu).re).max(0.0)
            / (m * u_bar.norm_sqr());
        let mean_sq = |xs: &[Complex<f64>]| xs.iter().map(|x| x.norm_sqr()).sum::<f64>() / m;
        let coh_y = y_bar.norm_sqr() / mean_sq(&ys);
        let coh_u = u_bar.norm_sqr() / mean_sq(&us);
        out.s.push(u_bar / r_bar);
        out.sp.push(y_bar / r_bar);
        out.p.push(p_hat);
        out.p_std.push(var_p.sqrt());
        out.var_u.push(var_u);
        out.var_y.push(var_y);
        out.coherence.push(coh_y.min(coh_u));
    }
    Ok(out)
}

impl Frf {
    /// The lowest and highest frequency of the longest run of consecutive lines whose
    /// coherence exceeds `threshold`, Hz.
    pub fn coherent_band(&self, threshold: f64) -> Option<(f64, f64)> {
        let mut best: Option<(usize, usize)> = None;
        let mut start = None;
        for i in 0..=self.f_hz.len() {
            let ok = i < self.f_hz.len() && self.coherence[i] > threshold;
            match (ok, start) {
                (true, None) => start = Some(i),
                (false, Some(s)) => {
                    if best.is_none_or(|(a, b)| i - s > b - a) {
                        best = Some((s, i));
                    }
                    start = None;
                }
                _ => {}
            }
        }
        best.map(|(a, b)| (self.f_hz[a], self.f_hz[b - 1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn period_is_found_bit_for_bit_and_only_then() {
        let one: Vec<f64> = (0..50).map(|t| (t as f64 * 0.37).sin()).collect();
        let rec: Vec<f64> = one.iter().cycle().take(200).copied().collect();
        assert_eq!(find_period(&rec), Some(50));
        let mut broken = rec.clone();
        broken[120] += 1e-15;
        assert_eq!(find_period(&broken), None);
        assert_eq!(find_period(&one), None);
    }

    #[test]
    fn known_system_in_closed_loop_is_recovered_exactly_without_noise() {
        // u = r − c·y_prev (a P controller around y⁺ = a y + b u), periodic steady state.
        let (n, a, b, c) = (64usize, 0.9, 0.5, 0.4);
        let lines = [1usize, 3, 5, 7];
        let r: Vec<f64> = (0..n * 40)
            .map(|t| {
                lines
                    .iter()
                    .map(|&k| (2.0 * std::f64::consts::PI * (k * t) as f64 / n as f64).cos())
                    .sum()
            })
            .collect();
        let (mut y, mut ys, mut us) = (0.0, Vec::new(), Vec::new());
        for &rt in &r {
            let u = rt - c * y;
            ys.push(y);
            us.push(u);
            y = a * y + b * u;
        }
        let frf = estimate_frf(&r, &us, &ys, n, &lines, 30, 1.0).expect("frf");
        for (i, &k) in lines.iter().enumerate() {
            let w = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
            let z = Complex::new(w.cos(), w.sin());
            let p = Complex::new(b, 0.0) / (z - a);
            let s = Complex::new(1.0, 0.0) / (1.0 + p * c);
            assert!((frf.p[i] - p).norm() < 1e-9 * p.norm(), "{k}");
            assert!((frf.s[i] - s).norm() < 1e-9, "{k}");
            assert!((frf.sp[i] - p * s).norm() < 1e-9, "{k}");
            assert!(frf.coherence[i] > 1.0 - 1e-12);
        }
        assert_eq!(excited_lines(&r[..n]), lines);
    }
}
