use nalgebra::Complex;

use super::DiscreteSs;

/// Classical margins of an open loop L(z) under negative feedback.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LoopMargins {
    /// Lowest frequency where |L| = 1 (the open-loop bandwidth), Hz.
    pub crossover_hz: f64,
    /// 180° + ∠L at the crossover, degrees.
    pub phase_margin_deg: f64,
    /// Frequency of the phase crossover (∠L = −180°) with the smallest margin above the
    /// crossover, Hz.
    pub phase_crossover_hz: f64,
    /// 1/|L| at that phase crossover, dB.
    pub gain_margin_db: f64,
    /// Peak of the sensitivity |1/(1+L)|, dB (the modulus margin is its inverse).
    pub sensitivity_peak_db: f64,
}

/// Margins of `open_loop` from its frequency response on a fine logarithmic grid between
/// `f_min_hz` and the Nyquist frequency, each crossing refined by bisection.
pub fn loop_margins(open_loop: &DiscreteSs, f_min_hz: f64) -> Option<LoopMargins> {
    let nyquist = 0.5 / open_loop.period_s;
    let n = 20_000;
    let freqs: Vec<f64> = (0..=n)
        .map(|i| f_min_hz * (nyquist * 0.999_999 / f_min_hz).powf(i as f64 / n as f64))
        .collect();
    let resp = open_loop.freq_response(&freqs);
    let at = |f: f64| open_loop.freq_response(&[f])[0];
    let refine = |lo: f64, hi: f64, g: &dyn Fn(Complex<f64>) -> f64| {
        let (mut lo, mut hi) = (lo, hi);
        let s_lo = g(at(lo)).signum();
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if g(at(mid)).signum() == s_lo {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    };

    let mag_minus_one = |l: Complex<f64>| l.norm() - 1.0;
    let crossover_hz = (1..freqs.len())
        .find(|&i| mag_minus_one(resp[i - 1]) > 0.0 && mag_minus_one(resp[i]) <= 0.0)
        .map(|i| refine(freqs[i - 1], freqs[i], &mag_minus_one))?;
    let phase_margin_deg = (-at(crossover_hz)).arg().to_degrees();

    // Phase crossovers: L crosses the negative real axis.
    let imag = |l: Complex<f64>| l.im;
    let mut best: Option<(f64, f64)> = None;
    for i in 1..freqs.len() {
        if freqs[i] <= crossover_hz || imag(resp[i - 1]).signum() == imag(resp[i]).signum() {
            continue;
        }
        if resp[i].re >= 0.0 && resp[i - 1].re >= 0.0 {
            continue;
        }
        let f = refine(freqs[i - 1], freqs[i], &imag);
        let l = at(f);
        if l.re < 0.0 {
            let gm = -20.0 * l.norm().log10();
            if best.is_none_or(|(_, g)| gm < g) {
                best = Some((f, gm));
            }
        }
    }
    let (phase_crossover_hz, gain_margin_db) = best.unwrap_or((f64::NAN, f64::INFINITY));
    let sensitivity_peak_db = resp
        .iter()
        .map(|l| -20.0 * (Complex::new(1.0, 0.0) + l).norm().log10())
        .fold(f64::NEG_INFINITY, f64::max);
    Some(LoopMargins {
        crossover_hz,
        phase_margin_deg,
        phase_crossover_hz,
        gain_margin_db,
        sensitivity_peak_db,
    })
}
