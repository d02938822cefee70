//! The parametric model fitted to a measured FRF: the structure of the repaired seed-000 plant
//! (`control/models/seed000-wafer-stage.json`, `plant.structure`),
//!
//! P(s) = 1/(m s²) · (s²/ωa² + 2ζa s/ωa + 1) / ((s²/ω1² + 2ζ1 s/ω1 + 1)(s²/ω2² + 2ζ2 s/ω2 + 1))
//!        · (1 − s/ωd1)(1 − s/ωd2) / ((1 + s/ωd1)(1 + s/ωd2)),
//!
//! discretised by matched pole-zero mapping (z = e^{sΔT}, the surplus zeros at z = −1, the gain
//! matched to T²/m at z → 1: the double integrator's ZOH), times z^{−n} for a whole-sample
//! delay n. The fit is weighted nonlinear least squares on the log of the ratio of measured to
//! model response, ε_i = w_i · ln(P̂_i / P(θ, f_i)) (real part: log magnitude, imaginary part:
//! phase), w_i = |P̂_i| / std(P̂_i): to first order this is (P̂_i − P_i)/std(P̂_i), the
//! maximum-likelihood criterion for independent complex Gaussian errors on each line, but its
//! gradient does not vanish far from the optimum as the linear error's does. Levenberg-Marquardt
//! in the logarithms of the nine positive parameters, from a few starts around a prior (the
//! shipped model) with the mass taken from the low-frequency lines; each whole-sample delay up to
//! the option's is tried and the least cost kept.

use nalgebra::{Complex, DMatrix, DVector};
use serde::Serialize;
use serde_json::{Value, json};

use super::{Frf, IdentError};
use crate::lti::DiscreteSs;

/// The physical parameters of the seed-000 plant structure.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StageParams {
    /// Rigid-body mass m, kg.
    pub mass_kg: f64,
    /// Anti-resonance frequency, Hz.
    pub fa_hz: f64,
    /// Anti-resonance damping ratio.
    pub za: f64,
    /// First resonance, Hz.
    pub f1_hz: f64,
    /// Its damping ratio.
    pub z1: f64,
    /// Second resonance, Hz.
    pub f2_hz: f64,
    /// Its damping ratio.
    pub z2: f64,
    /// First all-pass corner, Hz.
    pub fd1_hz: f64,
    /// Second all-pass corner, Hz.
    pub fd2_hz: f64,
    /// Whole samples of delay beyond the structure's.
    pub delay_samples: usize,
}

const N_FREE: usize = 9;
const TWO_PI: f64 = 2.0 * std::f64::consts::PI;

fn pair(f_hz: f64, zeta: f64, t: f64) -> Complex<f64> {
    let w = TWO_PI * f_hz;
    (Complex::new(-zeta * w, w * (1.0 - zeta * zeta).sqrt()) * t).exp()
}

fn eval_section(s: &[f64; 6], z: Complex<f64>) -> Complex<f64> {
    let z2 = z * z;
    (z2 * s[0] + z * s[1] + s[2]) / (z2 * s[3] + z * s[4] + s[5])
}

impl StageParams {
    /// The parameters of a model file's plant (`plant.params`: m, fa, za, f1, z1, f2, z2, fd1,
    /// fd2, and `delay_samples` if present).
    pub fn from_model_json(text: &str) -> Result<Self, IdentError> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| IdentError(format!("model file: {e}")))?;
        let p = &v["plant"]["params"];
        let get = |k: &str| {
            p[k].as_f64()
                .ok_or_else(|| IdentError(format!("model file: plant.params.{k} is missing")))
        };
        let s = Self {
            mass_kg: get("m")?,
            fa_hz: get("fa")?,
            za: get("za")?,
            f1_hz: get("f1")?,
            z1: get("z1")?,
            f2_hz: get("f2")?,
            z2: get("z2")?,
            fd1_hz: get("fd1")?,
            fd2_hz: get("fd2")?,
            delay_samples: p["delay_samples"].as_u64().unwrap_or(0) as usize,
        };
        s.check(v["dT_s"].as_f64().unwrap_or(1.0 / 5000.0))?;
        Ok(s)
    }

    /// The shipped seed-000 plant's parameters.
    pub fn seed000() -> Self {
        Self::from_model_json(crate::models::SEED000_JSON).expect("the shipped file has them")
    }

    /// Every value positive and finite, dampings below 1, frequencies below Nyquist.
    pub fn check(&self, period_s: f64) -> Result<(), IdentError> {
        let nyq = 0.5 / period_s;
        let ok_f = |f: f64| f.is_finite() && f > 0.0 && f < nyq;
        let ok_z = |z: f64| z.is_finite() && z > 0.0 && z < 1.0;
        let ok = self.mass_kg.is_finite()
            && self.mass_kg > 0.0
            && [self.fa_hz, self.f1_hz, self.f2_hz, self.fd1_hz, self.fd2_hz]
                .into_iter()
                .all(ok_f)
            && [self.za, self.z1, self.z2].into_iter().all(ok_z);
        if ok {
            Ok(())
        } else {
            Err(IdentError(format!(
                "stage parameters out of range (mass > 0, 0 < f < {nyq} Hz, 0 < zeta < 1): {self:?}"
            )))
        }
    }

    fn free(&self) -> [f64; N_FREE] {
        [
            self.mass_kg,
            self.fa_hz,
            self.za,
            self.f1_hz,
            self.z1,
            self.f2_hz,
            self.z2,
            self.fd1_hz,
            self.fd2_hz,
        ]
    }

    fn from_free(x: &[f64], delay_samples: usize) -> Self {
        Self {
            mass_kg: x[0],
            fa_hz: x[1],
            za: x[2],
            f1_hz: x[3],
            z1: x[4],
            f2_hz: x[5],
            z2: x[6],
            fd1_hz: x[7],
            fd2_hz: x[8],
            delay_samples,
        }
    }

    /// The discrete plant as second-order sections [b0, b1, b2, a0, a1, a2], in the order and
    /// grouping of the shipped file: k·A(z)/(z − 1)², (z + 1)(z − e^{ωd2 T})/R1(z),
    /// (z + 1)²/R2(z), (z − e^{ωd1 T})/((z − e^{−ωd1 T})(z − e^{−ωd2 T})), then z⁻² or z⁻¹
    /// sections for the delay (each two states: an odd delay carries one state cancelled at
    /// z = 0, and a model with a delay is no longer the 8-state plant a simulation steps).
    pub fn sections(&self, period_s: f64) -> Vec<[f64; 6]> {
        let t = period_s;
        let qa = pair(self.fa_hz, self.za, t);
        let q1 = pair(self.f1_hz, self.z1, t);
        let q2 = pair(self.f2_hz, self.z2, t);
        let (ed1, ed2) = (
            (TWO_PI * self.fd1_hz * t).exp(),
            (TWO_PI * self.fd2_hz * t).exp(),
        );
        let (pd1, pd2) = (1.0 / ed1, 1.0 / ed2);
        let quad = |q: Complex<f64>| [1.0, -2.0 * q.re, q.norm_sqr()];
        let [_, a_b1, a_b2] = quad(qa);
        let [_, r1_1, r1_2] = quad(q1);
        let [_, r2_1, r2_2] = quad(q2);
        let mut secs = vec![
            [1.0, a_b1, a_b2, 1.0, -2.0, 1.0],
            [1.0, 1.0 - ed2, -ed2, 1.0, r1_1, r1_2],
            [1.0, 2.0, 1.0, 1.0, r2_1, r2_2],
            [0.0, 1.0, -ed1, 1.0, -(pd1 + pd2), pd1 * pd2],
        ];
        // Gain: k · rest(1) = T²/m, rest = everything but 1/(z − 1)².
        let one = Complex::new(1.0, 0.0);
        let rest = secs[1..]
            .iter()
            .map(|s| eval_section(s, one).re)
            .product::<f64>()
            * (1.0 + a_b1 + a_b2);
        let k = t * t / (self.mass_kg * rest);
        for c in &mut secs[0][..3] {
            *c *= k;
        }
        for _ in 0..self.delay_samples / 2 {
            secs.push([0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        }
        if self.delay_samples % 2 == 1 {
            secs.push([0.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
        }
        secs
    }

    /// P(e^{j2πfT}) at each frequency, m/N.
    pub fn response(&self, freqs_hz: &[f64], period_s: f64) -> Vec<Complex<f64>> {
        let secs = self.sections(period_s);
        freqs_hz
            .iter()
            .map(|f| {
                let z = Complex::from_polar(1.0, TWO_PI * f * period_s);
                secs.iter().map(|s| eval_section(s, z)).product()
            })
            .collect()
    }

    /// The plant as the cascade state space of its sections (the file's `cascade_ss`).
    pub fn plant(&self, period_s: f64) -> DiscreteSs {
        DiscreteSs::from_sos(&self.sections(period_s), period_s).expect("finite sections")
    }

    /// The 2(n)-order all-pass's delay at DC plus the whole samples, s:
    /// 2/ωd1 + 2/ωd2 + n T.
    pub fn delay_s(&self, period_s: f64) -> f64 {
        2.0 / (TWO_PI * self.fd1_hz)
            + 2.0 / (TWO_PI * self.fd2_hz)
            + self.delay_samples as f64 * period_s
    }

    /// The zeros, poles and gain of the discrete plant.
    fn zpk(&self, period_s: f64) -> (Vec<Complex<f64>>, Vec<Complex<f64>>, f64) {
        let t = period_s;
        let qa = pair(self.fa_hz, self.za, t);
        let q1 = pair(self.f1_hz, self.z1, t);
        let q2 = pair(self.f2_hz, self.z2, t);
        let (ed1, ed2) = (
            (TWO_PI * self.fd1_hz * t).exp(),
            (TWO_PI * self.fd2_hz * t).exp(),
        );
        let c = |x: f64| Complex::new(x, 0.0);
        let zeros = vec![c(-1.0), c(-1.0), c(-1.0), qa, qa.conj(), c(ed1), c(ed2)];
        let mut poles = vec![
            c(1.0),
            c(1.0),
            q1,
            q1.conj(),
            q2,
            q2.conj(),
            c(1.0 / ed1),
            c(1.0 / ed2),
        ];
        poles.extend(std::iter::repeat_n(c(0.0), self.delay_samples));
        (zeros, poles, self.sections(t)[0][0])
    }
}

/// What the fit may use and try.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FitOptions {
    /// Lines below this frequency are left out, Hz.
    pub f_lo_hz: f64,
    /// Lines above this frequency are left out, Hz.
    pub f_hi_hz: f64,
    /// Whole-sample delays tried: 0 to this.
    pub max_delay_samples: usize,
    /// Levenberg-Marquardt iterations per start.
    pub max_iterations: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            f_lo_hz: 0.0,
            f_hi_hz: f64::INFINITY,
            max_delay_samples: 2,
            max_iterations: 200,
        }
    }
}

/// The model against the measurement over one band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BandResidual {
    /// Lower edge, Hz.
    pub f_lo_hz: f64,
    /// Upper edge, Hz.
    pub f_hi_hz: f64,
    /// Lines in the band.
    pub lines: usize,
    /// RMS of 20 log10 |P̂/P|, dB.
    pub rms_db: f64,
    /// Largest |20 log10 |P̂/P||, dB.
    pub max_abs_db: f64,
    /// RMS of ∠(P̂/P), degrees.
    pub rms_deg: f64,
    /// Largest |∠(P̂/P)|, degrees.
    pub max_abs_deg: f64,
    /// Mean of |P̂ − P|² / var(P̂) per line (≈ 1 when the model explains all but the noise).
    pub normalised: f64,
}

/// A fitted model.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StageFit {
    /// The parameters.
    pub params: StageParams,
    /// One standard deviation of each free parameter, relative (from (JᵀJ)⁻¹ in the
    /// logarithms, scaled by the cost per degree of freedom), in the order m, fa, za, f1, z1,
    /// f2, z2, fd1, fd2.
    pub rel_std: [f64; N_FREE],
    /// The weighted cost Σ|ε|² at the optimum.
    pub cost: f64,
    /// Real residuals minus parameters.
    pub dof: usize,
    /// Lines the fit used.
    pub lines: usize,
    /// LM iterations of the start that won.
    pub iterations: usize,
    /// The residual per band.
    pub bands: Vec<BandResidual>,
    /// ΔT, s.
    pub period_s: f64,
}

struct Data {
    f_hz: Vec<f64>,
    p: Vec<Complex<f64>>,
    w: Vec<f64>,
}

fn residuals(data: &Data, x: &[f64], delay: usize, t: f64) -> Option<DVector<f64>> {
    let params = StageParams::from_free(x, delay);
    params.check(t).ok()?;
    let h = params.response(&data.f_hz, t);
    let mut r = DVector::zeros(2 * data.f_hz.len());
    for i in 0..data.f_hz.len() {
        let e = (data.p[i] / h[i]).ln() * data.w[i];
        r[2 * i] = e.re;
        r[2 * i + 1] = e.im;
    }
    r.iter().all(|v| v.is_finite()).then_some(r)
}

/// Levenberg-Marquardt in θ = ln x from `x0`; returns (x, cost, iterations, JᵀJ at the end).
fn levenberg_marquardt(
    data: &Data,
    x0: [f64; N_FREE],
    delay: usize,
    t: f64,
    max_iterations: usize,
) -> Option<([f64; N_FREE], f64, usize, DMatrix<f64>)> {
    let to_x = |th: &DVector<f64>| -> [f64; N_FREE] { std::array::from_fn(|i| th[i].exp()) };
    let mut th = DVector::from_iterator(N_FREE, x0.iter().map(|v| v.ln()));
    let mut r = residuals(data, &to_x(&th), delay, t)?;
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut jtj = DMatrix::zeros(N_FREE, N_FREE);
    let mut iterations = 0;
    for it in 0..max_iterations {
        iterations = it + 1;
        let h = 1e-6;
        let mut jac = DMatrix::zeros(r.len(), N_FREE);
        for j in 0..N_FREE {
            let mut up = th.clone();
            up[j] += h;
            let mut dn = th.clone();
            dn[j] -= h;
            let (Some(ru), Some(rd)) = (
                residuals(data, &to_x(&up), delay, t),
                residuals(data, &to_x(&dn), delay, t),
            ) else {
                return Some((to_x(&th), cost, iterations, jtj));
            };
            jac.set_column(j, &((ru - rd) / (2.0 * h)));
        }
        jtj = jac.transpose() * &jac;
        let g = jac.transpose() * &r;
        let mut improved = false;
        while lambda < 1e12 {
            let mut a = jtj.clone();
            for i in 0..N_FREE {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 4.0;
                continue;
            };
            let cand = &th + &step;
            match residuals(data, &to_x(&cand), delay, t) {
                Some(rc) if rc.norm_squared() < cost => {
                    let new_cost = rc.norm_squared();
                    let small = step.amax() < 1e-12 || cost - new_cost <= 1e-15 * cost;
                    th = cand;
                    r = rc;
                    cost = new_cost;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = !small;
                    break;
                }
                _ => lambda *= 4.0,
            }
        }
        if !improved {
            break;
        }
    }
    Some((to_x(&th), cost, iterations, jtj))
}

/// The band edges the residual is reported over, Hz: decades split at 2 and 5.
const BAND_EDGES_HZ: [f64; 11] = [
    1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0,
];

/// The model's residual against `frf` per band (edges at 1-2-5 steps, the measurement's
/// ends).
pub fn band_residuals(frf: &Frf, params: &StageParams, lines: &[usize]) -> Vec<BandResidual> {
    let t = frf.sample_period_s;
    let f: Vec<f64> = lines.iter().map(|&i| frf.f_hz[i]).collect();
    let h = params.response(&f, t);
    let Some((&lo, &hi)) = f.first().zip(f.last()) else {
        return Vec::new();
    };
    let mut edges = vec![lo];
    edges.extend(BAND_EDGES_HZ.iter().copied().filter(|&e| e > lo && e < hi));
    edges.sort_by(f64::total_cmp);
    edges.dedup();
    edges.push(hi);
    let mut out = Vec::new();
    for w in edges.windows(2) {
        let last = w[1] == hi;
        let idx: Vec<usize> = (0..f.len())
            .filter(|&i| f[i] >= w[0] && (f[i] < w[1] || (last && f[i] <= w[1])))
            .collect();
        if idx.is_empty() {
            continue;
        }
        let n = idx.len() as f64;
        let mut b = BandResidual {
            f_lo_hz: w[0],
            f_hi_hz: w[1],
            lines: idx.len(),
            rms_db: 0.0,
            max_abs_db: 0.0,
            rms_deg: 0.0,
            max_abs_deg: 0.0,
            normalised: 0.0,
        };
        for &i in &idx {
            let m = lines[i];
            let ratio = frf.p[m] / h[i];
            let db = 20.0 * ratio.norm().log10();
            let deg = ratio.arg().to_degrees();
            b.rms_db += db * db / n;
            b.rms_deg += deg * deg / n;
            b.max_abs_db = b.max_abs_db.max(db.abs());
            b.max_abs_deg = b.max_abs_deg.max(deg.abs());
            b.normalised += (frf.p[m] - h[i]).norm_sqr() / frf.p_std[m].powi(2).max(1e-300) / n;
        }
        b.rms_db = b.rms_db.sqrt();
        b.rms_deg = b.rms_deg.sqrt();
        out.push(b);
    }
    out
}

/// Fits the seed-000 structure to `frf`, starting around `prior`.
pub fn fit_stage(
    frf: &Frf,
    prior: &StageParams,
    options: &FitOptions,
) -> Result<StageFit, IdentError> {
    let t = frf.sample_period_s;
    prior.check(t)?;
    let lines: Vec<usize> = (0..frf.f_hz.len())
        .filter(|&i| {
            let f = frf.f_hz[i];
            f >= options.f_lo_hz
                && f <= options.f_hi_hz
                && frf.p[i].norm().is_finite()
                && frf.p[i].norm() > 0.0
                && frf.p_std[i].is_finite()
        })
        .collect();
    if lines.len() < N_FREE {
        return Err(IdentError(format!(
            "{} usable lines in {}:{} Hz; the fit of {N_FREE} parameters needs more",
            lines.len(),
            options.f_lo_hz,
            options.f_hi_hz
        )));
    }
    // A line's weight √2·|P̂|/std(P̂), so that each real residual (log magnitude, phase) has
    // unit variance and cost/dof ≈ 1 when the model explains all but the noise; capped at 1e6
    // (no line is trusted beyond 1 ppm: a noiseless record would otherwise weigh infinitely).
    let data = Data {
        f_hz: lines.iter().map(|&i| frf.f_hz[i]).collect(),
        p: lines.iter().map(|&i| frf.p[i]).collect(),
        w: lines
            .iter()
            .map(|&i| (std::f64::consts::SQRT_2 * frf.p[i].norm() / frf.p_std[i]).min(1e6))
            .collect(),
    };
    // The mass from the lowest tenth of the lines: there P ≈ the prior's shape scaled by
    // m_prior/m (median of the magnitude ratios).
    let low = (data.f_hz.len() / 10).max(1);
    let h_prior = prior.response(&data.f_hz[..low], t);
    let mut ratios: Vec<f64> = (0..low)
        .map(|i| h_prior[i].norm() / data.p[i].norm())
        .collect();
    ratios.sort_by(f64::total_cmp);
    let m0 = prior.mass_kg * ratios[low / 2];
    let mut best: Option<(StageParams, f64, usize, DMatrix<f64>)> = None;
    for delay in 0..=options.max_delay_samples {
        for s1 in [0.8, 0.9, 1.0, 1.1, 1.25] {
            for s2 in [0.9, 1.0, 1.1] {
                let mut x0 = prior.free();
                x0[0] = m0;
                x0[3] *= s1;
                x0[5] *= s2;
                let Some((x, cost, its, jtj)) =
                    levenberg_marquardt(&data, x0, delay, t, options.max_iterations)
                else {
                    continue;
                };
                if best.as_ref().is_none_or(|b| cost < b.1) {
                    best = Some((StageParams::from_free(&x, delay), cost, its, jtj));
                }
            }
        }
    }
    let (mut params, cost, iterations, jtj) =
        best.ok_or_else(|| IdentError("no start of the fit gave a finite residual".into()))?;
    // The all-pass is symmetric in its two corners: name the higher one fd1, as the shipped
    // file does (the covariance below is unchanged by the swap but for its order).
    let swapped = params.fd1_hz < params.fd2_hz;
    if swapped {
        std::mem::swap(&mut params.fd1_hz, &mut params.fd2_hz);
    }
    let dof = (2 * lines.len()).saturating_sub(N_FREE).max(1);
    let scale = cost / dof as f64;
    let rel_std = match jtj.clone().try_inverse() {
        Some(inv) => std::array::from_fn(|i| {
            let j = match (swapped, i) {
                (true, 7) => 8,
                (true, 8) => 7,
                _ => i,
            };
            (inv[(j, j)].max(0.0) * scale).sqrt()
        }),
        None => [f64::NAN; N_FREE],
    };
    Ok(StageFit {
        bands: band_residuals(frf, &params, &lines),
        params,
        rel_std,
        cost,
        dof,
        lines: lines.len(),
        iterations,
        period_s: t,
    })
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

impl StageParams {
    /// A model file in the format of `control/models/seed000-wafer-stage.json`: this plant
    /// (params, tf, zpk, sos, cascade_ss) beside the controller and PD gains of `source` (the
    /// model file the loop runs), `derived.m_kg` the fitted mass; `identified` carries what
    /// the measurement and fit were (free JSON from the caller).
    pub fn model_file_json(&self, source: &str, identified: Value) -> Result<String, IdentError> {
        let mut v: Value =
            serde_json::from_str(source).map_err(|e| IdentError(format!("model file: {e}")))?;
        let t = v["dT_s"]
            .as_f64()
            .ok_or_else(|| IdentError("model file: dT_s is missing".into()))?;
        self.check(t)?;
        let secs = self.sections(t);
        let (num, den) = secs.iter().fold((vec![1.0], vec![1.0]), |(n, d), s| {
            (poly_mul(&n, &s[..3]), poly_mul(&d, &s[3..]))
        });
        let ss = self.plant(t);
        let (zeros, poles, gain) = self.zpk(t);
        let cplx = |zs: &[Complex<f64>]| zs.iter().map(|z| [z.re, z.im]).collect::<Vec<_>>();
        let n = ss.order();
        let a: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..n).map(|j| ss.a[(i, j)]).collect())
            .collect();
        v["about"] = json!(
            "A stage plant identified in closed loop (tuner-client identify): the seed-000 \
             structure fitted to a measured FRF, beside the controller C_fb of the model file the \
             loop ran. Sample time dT_s. See 'identified' for the measurement and the fit."
        );
        if let Some(o) = v.as_object_mut() {
            o.remove("printed");
            o.remove("paper_check");
        }
        v["plant"] = json!({
            "structure": "P(s) = 1/(m s^2) * (s^2/wa^2 + 2 za s/wa + 1) / ((s^2/w1^2 + 2 z1 s/w1 + 1)(s^2/w2^2 + 2 z2 s/w2 + 1)) * (1 - s/wd1)(1 - s/wd2)/((1 + s/wd1)(1 + s/wd2)) * z^-delay_samples; discretised by matched pole-zero (z = e^{sT}), surplus zeros at z = -1, relative degree 1 + delay_samples. Frequencies f in Hz (w = 2 pi f).",
            "params": {
                "m": self.mass_kg, "f1": self.f1_hz, "z1": self.z1, "f2": self.f2_hz,
                "z2": self.z2, "fd1": self.fd1_hz, "fd2": self.fd2_hz, "fa": self.fa_hz,
                "za": self.za, "delay_samples": self.delay_samples,
            },
            "tf": {"num": num, "den": den},
            "zpk": {"zeros": cplx(&zeros), "poles": cplx(&poles), "gain": gain},
            "sos": secs,
            "sos_note": "each row [b0, b1, b2, a0, a1, a2]: (b0 z^2 + b1 z + b2)/(a0 z^2 + a1 z + a2); the product of the rows is the transfer function",
            "cascade_ss": {
                "A": a,
                "B": ss.b.iter().copied().collect::<Vec<_>>(),
                "C": ss.c.iter().copied().collect::<Vec<_>>(),
                "D": ss.d,
                "note": "the cascade of the second-order sections, first row first",
            },
        });
        v["derived"]["m_kg"] = json!(self.mass_kg);
        v["derived"]["gamma"] = json!(1.0 / self.mass_kg);
        v["derived"]["allpass_delay_ms"] = json!(self.delay_s(t) * 1e3);
        // The mass line between the anti-resonance and the first resonance,
        // P ≈ (ω1/ωa)² / (m s²): the mass the stage shows there.
        v["derived"]["hf_mass_kg"] = json!(self.mass_kg * (self.fa_hz / self.f1_hz).powi(2));
        v["identified"] = identified;
        serde_json::to_string_pretty(&v).map_err(|e| IdentError(format!("model file: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{SEED000_JSON, seed000};

    const T: f64 = 1.0 / 5000.0;

    #[test]
    fn shipped_parameters_rebuild_the_shipped_plant() {
        let p = StageParams::seed000();
        let model = seed000();
        let freqs: Vec<f64> = (1..250).map(|i| i as f64 * 10.0).collect();
        let ours = p.response(&freqs, T);
        let theirs = model.plant().freq_response(&freqs);
        for (a, b) in ours.iter().zip(&theirs) {
            assert!((a / b - 1.0).norm() < 1e-9, "{a} vs {b}");
        }
        let v: Value = serde_json::from_str(SEED000_JSON).expect("json");
        let shipped: Vec<[f64; 6]> =
            serde_json::from_value(v["plant"]["sos"].clone()).expect("sos");
        for (a, b) in p.sections(T).iter().zip(&shipped) {
            for (x, y) in a.iter().zip(b) {
                assert!(
                    (x - y).abs() <= 1e-9 * y.abs().max(1e-300),
                    "{a:?} vs {b:?}"
                );
            }
        }
    }

    #[test]
    fn written_model_file_loads_and_its_cascade_is_its_sections() {
        let mut p = StageParams::seed000();
        p.mass_kg *= 1.15;
        p.f1_hz *= 0.9;
        p.delay_samples = 1;
        let text = p
            .model_file_json(SEED000_JSON, json!({"test": true}))
            .expect("json");
        let file = crate::models::StageModelFile::from_json(&text).expect("loads");
        assert_eq!(file.mass_kg(), p.mass_kg);
        let freqs: Vec<f64> = (1..250).map(|i| i as f64 * 10.0).collect();
        for (a, b) in file
            .plant()
            .freq_response(&freqs)
            .iter()
            .zip(p.response(&freqs, T))
        {
            assert!((a / b - 1.0).norm() < 1e-9);
        }
        // A whole-sample delay is a section of its own, z/z² for one sample: two states, one of
        // them a pole-zero cancellation at z = 0 (harmless: inside the unit circle).
        assert_eq!(file.plant().order(), 10);
        assert_eq!(StageParams::from_model_json(&text).expect("params"), p);
        let v: Value = serde_json::from_str(&text).expect("json");
        let hf = v["derived"]["hf_mass_kg"].as_f64().expect("hf mass");
        assert!((hf / (p.mass_kg * (p.fa_hz / p.f1_hz).powi(2)) - 1.0).abs() < 1e-12);
        // The shipped file's derived value is the same formula on its parameters.
        let shipped: Value = serde_json::from_str(SEED000_JSON).expect("json");
        let s = StageParams::seed000();
        let want = shipped["derived"]["hf_mass_kg"]
            .as_f64()
            .expect("shipped hf mass");
        assert!((s.mass_kg * (s.fa_hz / s.f1_hz).powi(2) / want - 1.0).abs() < 1e-9);
    }
}
