//! `identify`: the plant's FRF measured in closed loop, the seed-000 structure fitted to it,
//! and the pictures and model file a control engineer reads. A thin shell over
//! `control::ident`: the daemon plays the multisine (its `[excitation]` envelope), the trace
//! carries it (`u_exc_n`, flag `EXCITING`), and the estimate and fit run on the traced
//! samples alone, so a recording of the same cycles gives the same result bit for bit.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use control::ident::frf::{TRANSIENT_PERIODS, excited_lines, find_period};
use control::ident::{FitOptions, Frf, StageFit, StageParams, estimate_frf, fit_stage};
use control::models::StageModelFile;
use ipc_types::{ExcitationRequest, TraceSample, trace_flags};
use plotters::prelude::*;
use serde_json::{Value, json};

use crate::experiment::drop_superseded;
use crate::ipc::Axis;
use crate::live::Tap;

/// What to excite.
#[derive(Debug, Clone, Copy)]
pub struct Request {
    /// The band, Hz.
    pub band_hz: (f64, f64),
    /// Peak force, N.
    pub peak_n: f64,
    /// Periods averaged (the daemon plays [`TRANSIENT_PERIODS`] more).
    pub periods: u32,
    /// Samples per period (`None`: half a second).
    pub period_samples: Option<u32>,
    /// The phases.
    pub signal: Signal,
    /// Seed of the phases.
    pub seed: u64,
}

/// The phases of the excitation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Signal {
    /// Random phases.
    Multisine,
    /// A linear sweep through the band once per period.
    Sweep,
}

impl From<Signal> for ipc_types::ExcitationSignal {
    fn from(s: Signal) -> Self {
        match s {
            Signal::Multisine => Self::Multisine,
            Signal::Sweep => Self::Sweep,
        }
    }
}

/// Parses `F1:F2`.
pub fn parse_band(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("expected F1:F2 in Hz, got {s:?}"))?;
    let f = |x: &str| {
        x.trim()
            .parse::<f64>()
            .map_err(|e| format!("{x:?} is not a frequency: {e}"))
    };
    Ok((f(a)?, f(b)?))
}

/// Runs the excitation on the axis and returns the trace from its first cycle to its last,
/// and the loop's rate.
pub fn run_live(axis: &Axis, req: &Request) -> Result<(Vec<TraceSample>, f64), String> {
    let st = axis.status_now()?;
    let rate_hz = st.rate_hz;
    let period_samples = req.period_samples.unwrap_or((rate_hz / 2.0).round() as u32);
    let total_periods = req.periods + TRANSIENT_PERIODS as u32;
    let exc = ExcitationRequest {
        f_lo_hz: req.band_hz.0,
        f_hi_hz: req.band_hz.1,
        peak_n: req.peak_n,
        seed: req.seed,
        period_samples,
        periods: total_periods,
        signal: ipc_types::ExcitationSignal::from(req.signal) as u32,
        reserved: 0,
    };
    let mut tap = Tap::open(axis)?;
    tap.pump()?;
    tap.start();
    let (_, start) = axis.identify(exc, &mut || tap.pump())?;
    tap.keep_from(start);
    let end = start + u64::from(period_samples) * u64::from(total_periods);
    // The excitation's own length, plus the time a realtime loop may lag.
    let timeout =
        Duration::from_secs_f64(f64::from(period_samples) * f64::from(total_periods) / rate_hz)
            + Duration::from_secs(30);
    let t0 = Instant::now();
    while tap.buf.last().is_none_or(|s| s.cycle < end) {
        tap.pump()?;
        if tap
            .buf
            .last()
            .is_some_and(|s| s.state != ipc_types::ServoState::Enabled as u32)
        {
            return Err(format!(
                "axis {}: the loop left Enabled during the excitation (cycle {}); see its status",
                axis.name,
                tap.buf.last().map_or(0, |s| s.cycle)
            ));
        }
        if t0.elapsed() > timeout {
            return Err(format!(
                "axis {}: the excitation did not end within {} s",
                axis.name,
                timeout.as_secs()
            ));
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    // The trace is in; the estimate and fit take CPU seconds. Not at SCHED_FIFO (the trace's
    // priority): on a small host they would starve a loop and plant without priority (a
    // lockstep stack faulted on it).
    normal_priority();
    if let Some(lost) = tap.lost.take() {
        return Err(format!(
            "{lost}: identify again (the recorder keeps every sample)"
        ));
    }
    Ok((std::mem::take(&mut tap.buf), rate_hz))
}

/// Back to SCHED_OTHER after reading the trace at the tuner's real-time priority.
fn normal_priority() {
    use thread_priority::unix::{
        NormalThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    if let Err(e) = set_thread_priority_and_policy(
        thread_native_id(),
        thread_priority::ThreadPriority::Crossplatform(
            thread_priority::ThreadPriorityValue::try_from(0u8).expect("0 is valid"),
        ),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    ) {
        eprintln!(
            "tuner-client: cannot return to SCHED_OTHER ({e:?}); the fit runs at the trace's priority"
        );
    }
}

/// The trace of a recording and the daemon's rate stored in it.
pub fn read_recording(path: &Path) -> Result<(Vec<TraceSample>, f64), String> {
    use recorder::codec::{Sample, Stream};
    use recorder::read::{Item, load, scan};
    let buf = load(path)?;
    let (mut trace, mut rate) = (Vec::new(), None);
    let report = scan(&buf, |item| {
        match item {
            Item::Message { channel, data, .. } if channel.stream == Some(Stream::Trace) => {
                if let Some(Sample::Trace(t)) = Sample::read(Stream::Trace, data) {
                    trace.push(t);
                }
            }
            Item::Metadata(m) if m.name == "daemon" => {
                rate = m
                    .metadata
                    .get("rate_hz")
                    .and_then(|r| r.parse::<f64>().ok());
            }
            _ => {}
        }
        true
    })
    .map_err(|e| format!("{}: {e}", path.display()))?;
    report
        .intact()
        .map_err(|d| format!("{}: {d}", path.display()))?;
    drop_superseded(&mut trace);
    let rate = rate.ok_or_else(|| {
        format!(
            "{}: no daemon metadata (rate_hz) in the recording",
            path.display()
        )
    })?;
    Ok((trace, rate))
}

/// The result of one identification.
pub struct Identified {
    /// The measured responses.
    pub frf: Frf,
    /// The fitted model.
    pub fit: StageFit,
    /// The model file written from it.
    pub model_json: String,
    /// κ/ε limit of the fitted model and of the model the loop runs, N·s/m.
    pub limits: (Option<f64>, Option<f64>),
    /// First and last cycle of the excitation.
    pub cycles: (u64, u64),
    /// Cycles the loop never saw inside it (their position interpolated, realtime only).
    pub missed: usize,
    /// Peak over RMS of the excitation.
    pub crest_factor: f64,
}

/// Estimates and fits from the trace of one excitation (the first run of `EXCITING` cycles
/// in `trace`). `source_json` is the model file the loop runs: the fit starts from its plant
/// and the written model keeps its controller.
pub fn analyse(
    trace: &[TraceSample],
    rate_hz: f64,
    source_json: &str,
) -> Result<Identified, String> {
    let exciting = |s: &TraceSample| s.flags & trace_flags::EXCITING != 0;
    let first = trace
        .iter()
        .position(exciting)
        .ok_or("no excitation in the trace (no cycle flagged EXCITING)")?;
    let len = trace[first..].iter().take_while(|s| exciting(s)).count();
    let seg = &trace[first..first + len];
    if let Some(w) = seg.windows(2).find(|w| w[1].cycle != w[0].cycle + 1) {
        return Err(format!(
            "the trace of the excitation has a gap: cycle {} follows {}; identify again",
            w[1].cycle, w[0].cycle
        ));
    }
    if let Some(s) = seg
        .iter()
        .find(|s| !s.y_m.is_finite() || s.flags & trace_flags::BAD_SAMPLE != 0)
    {
        return Err(format!(
            "cycle {} of the excitation had no good sample; identify again",
            s.cycle
        ));
    }
    let r: Vec<f64> = seg.iter().map(|s| s.u_exc_n).collect();
    let u: Vec<f64> = seg.iter().map(|s| s.u_n).collect();
    let y: Vec<f64> = seg.iter().map(|s| s.y_m).collect();
    let n = find_period(&r).ok_or(
        "the excitation in the trace is not a whole number of identical periods (cut short?)",
    )?;
    let lines = excited_lines(&r[..n]);
    let t = 1.0 / rate_hz;
    let frf = estimate_frf(&r, &u, &y, n, &lines, TRANSIENT_PERIODS, t).map_err(|e| e.0)?;
    let prior = StageParams::from_model_json(source_json).map_err(|e| e.0)?;
    let fit = fit_stage(&frf, &prior, &FitOptions::default()).map_err(|e| e.0)?;
    let peak = r[..n].iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let rms = (r[..n].iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
    let identified = json!({
        "method": "closed-loop multisine, indirect estimate P = S_P / S averaged over periods, \
                   weighted Levenberg-Marquardt fit of the seed-000 structure",
        "cycles": [seg[0].cycle, seg[len - 1].cycle],
        "period_samples": n,
        "periods_averaged": frf.periods,
        "band_hz": [frf.f_hz.first(), frf.f_hz.last()],
        "lines": lines.len(),
        "fit": fit_summary(&fit),
    });
    let model_json = fit
        .params
        .model_file_json(source_json, identified)
        .map_err(|e| e.0)?;
    let limit = |text: &str| -> Result<Option<f64>, String> {
        let m = StageModelFile::from_json(text).map_err(|e| e.0)?;
        control::ismc::stability::kappa_over_eps_limit(&m, control::ismc::Derivative::Bdf2, 0.0)
            .map_err(|e| e.0)
    };
    Ok(Identified {
        limits: (limit(&model_json)?, limit(source_json)?),
        missed: seg
            .iter()
            .filter(|s| s.flags & trace_flags::MISSED != 0)
            .count(),
        cycles: (seg[0].cycle, seg[len - 1].cycle),
        crest_factor: peak / rms,
        frf,
        fit,
        model_json,
    })
}

fn fit_summary(fit: &StageFit) -> Value {
    let p = &fit.params;
    json!({
        "mass_kg": p.mass_kg,
        "modes": [{"f_hz": p.f1_hz, "zeta": p.z1}, {"f_hz": p.f2_hz, "zeta": p.z2}],
        "antiresonance": {"f_hz": p.fa_hz, "zeta": p.za},
        "allpass_hz": [p.fd1_hz, p.fd2_hz],
        "delay_samples": p.delay_samples,
        "rel_std": {
            "mass": fit.rel_std[0], "fa": fit.rel_std[1], "za": fit.rel_std[2],
            "f1": fit.rel_std[3], "z1": fit.rel_std[4], "f2": fit.rel_std[5],
            "z2": fit.rel_std[6], "fd1": fit.rel_std[7], "fd2": fit.rel_std[8],
        },
        "cost_per_dof": fit.cost / fit.dof as f64,
        "lines": fit.lines,
        "bands": fit.bands,
    })
}

/// The one JSON object of `--json`.
pub fn to_json(id: &Identified) -> Value {
    let mut v = fit_summary(&id.fit);
    v["cycles"] = json!([id.cycles.0, id.cycles.1]);
    v["missed_cycles"] = json!(id.missed);
    v["crest_factor"] = json!(id.crest_factor);
    v["period_samples"] = json!(id.frf.period_samples);
    v["periods_averaged"] = json!(id.frf.periods);
    v["excited_hz"] = json!([id.frf.f_hz.first(), id.frf.f_hz.last()]);
    v["coherence_above_0_9_hz"] = json!(id.frf.coherent_band(0.9));
    v["kappa_over_eps_limit"] = json!({"fitted": id.limits.0, "model": id.limits.1});
    v
}

/// Prints the table (or the JSON) and writes the model file, CSV and plots into `out`.
pub fn report(id: &Identified, out: Option<&PathBuf>, json_out: bool) -> Result<(), String> {
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let w = |name: &str, text: &str| {
            std::fs::write(dir.join(name), text)
                .map_err(|e| format!("{}: {e}", dir.join(name).display()))
        };
        w("model.json", &id.model_json)?;
        w("identify.json", &format!("{}\n", to_json(id)))?;
        let mut csv = String::from(
            "f_hz,p_re,p_im,p_std,coherence,s_re,s_im,sp_re,sp_im,var_u,var_y,fit_re,fit_im\n",
        );
        let h = id.fit.params.response(&id.frf.f_hz, id.frf.sample_period_s);
        let f = &id.frf;
        for (i, h) in h.iter().enumerate() {
            csv += &format!(
                "{},{:e},{:e},{:e},{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e}\n",
                f.f_hz[i],
                f.p[i].re,
                f.p[i].im,
                f.p_std[i],
                f.coherence[i],
                f.s[i].re,
                f.s[i].im,
                f.sp[i].re,
                f.sp[i].im,
                f.var_u[i],
                f.var_y[i],
                h.re,
                h.im
            );
        }
        w("frf.csv", &csv)?;
        bode(id, &dir.join("bode.png")).map_err(|e| format!("bode.png: {e}"))?;
        sensitivities(id, &dir.join("sensitivity.png"))
            .map_err(|e| format!("sensitivity.png: {e}"))?;
    }
    if json_out {
        println!("{}", to_json(id));
        return Ok(());
    }
    let p = &id.fit.params;
    let s = &id.fit.rel_std;
    let f = &id.frf;
    println!(
        "excitation: cycles {}-{}, {} lines {:.1}-{:.1} Hz, {} periods of {} samples averaged, crest factor {:.2}, {} missed cycles",
        id.cycles.0,
        id.cycles.1,
        f.lines.len(),
        f.f_hz[0],
        f.f_hz[f.f_hz.len() - 1],
        f.periods,
        f.period_samples,
        id.crest_factor,
        id.missed
    );
    match f.coherent_band(0.9) {
        Some((a, b)) => println!("coherence > 0.9 from {a:.1} to {b:.1} Hz"),
        None => println!("coherence > 0.9 nowhere: raise --amplitude or --periods"),
    }
    println!("fitted (± 1σ):");
    let row = |name: &str, v: f64, unit: &str, rs: f64| {
        println!("  {name:<22} {v:>12.5} {unit:<3} ± {:.2e} %", 100.0 * rs);
    };
    row("mass", p.mass_kg, "kg", s[0]);
    row("resonance 1", p.f1_hz, "Hz", s[3]);
    row("  damping", p.z1, "", s[4]);
    row("resonance 2", p.f2_hz, "Hz", s[5]);
    row("  damping", p.z2, "", s[6]);
    row("anti-resonance", p.fa_hz, "Hz", s[1]);
    row("  damping", p.za, "", s[2]);
    row("all-pass corner 1", p.fd1_hz, "Hz", s[7]);
    row("all-pass corner 2", p.fd2_hz, "Hz", s[8]);
    println!(
        "  whole-sample delay     {:>12}      (all-pass + delay {:.3} ms)",
        p.delay_samples,
        p.delay_s(f.sample_period_s) * 1e3
    );
    println!(
        "cost/dof {:.3} over {} lines; residual per band:",
        id.fit.cost / id.fit.dof as f64,
        id.fit.lines
    );
    for b in &id.fit.bands {
        println!(
            "  {:7.1}-{:7.1} Hz {:4} lines: rms {:.3} dB {:.2}°, max {:.3} dB {:.2}°, |ΔP|²/var {:.2}",
            b.f_lo_hz,
            b.f_hi_hz,
            b.lines,
            b.rms_db,
            b.rms_deg,
            b.max_abs_db,
            b.max_abs_deg,
            b.normalised
        );
    }
    let show = |l: Option<f64>| l.map_or("none".into(), |l| format!("{l:.0} N·s/m"));
    println!(
        "κ/ε limit (BDF2, zero delay): fitted model {}, the loop's model {}",
        show(id.limits.0),
        show(id.limits.1)
    );
    Ok(())
}

type Plot = Result<(), Box<dyn std::error::Error>>;

fn db(x: f64) -> f64 {
    20.0 * x.log10()
}

/// Magnitude and phase of P: the measured lines shaded by their coherence (dark: > 0.9),
/// the fitted model on top.
fn bode(id: &Identified, path: &Path) -> Plot {
    let f = &id.frf;
    let h = id.fit.params.response(&f.f_hz, f.sample_period_s);
    let root = BitMapBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(420);
    let (f0, f1) = (f.f_hz[0], f.f_hz[f.f_hz.len() - 1]);
    let mags: Vec<f64> = f.p.iter().chain(&h).map(|p| db(p.norm())).collect();
    let (lo, hi) = mags
        .iter()
        .filter(|m| m.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
            (a.min(m), b.max(m))
        });
    let shade = |c: f64| {
        let c = c.clamp(0.0, 1.0);
        if c > 0.9 {
            RGBColor(20, 60, 160).filled()
        } else {
            RGBColor(150 + (100.0 * (0.9 - c)) as u8, 170, 200).filled()
        }
    };
    let mut chart = ChartBuilder::on(&top)
        .caption(
            format!(
                "plant P: measured (dark: coherence > 0.9), fit: m = {:.2} kg, {:.1} Hz, {:.1} Hz",
                id.fit.params.mass_kg, id.fit.params.f1_hz, id.fit.params.f2_hz
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d((f0..f1).log_scale(), (lo - 5.0)..(hi + 5.0))?;
    chart.configure_mesh().y_desc("|P| [dB m/N]").draw()?;
    chart.draw_series(
        f.f_hz
            .iter()
            .zip(&f.p)
            .zip(&f.coherence)
            .map(|((&x, p), &c)| Circle::new((x, db(p.norm())), 2, shade(c))),
    )?;
    chart.draw_series(LineSeries::new(
        f.f_hz.iter().zip(&h).map(|(&x, p)| (x, db(p.norm()))),
        RED.stroke_width(2),
    ))?;
    let mut chart = ChartBuilder::on(&bottom)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d((f0..f1).log_scale(), -180.0..180.0)?;
    chart
        .configure_mesh()
        .x_desc("f [Hz]")
        .y_desc("∠P [deg]")
        .draw()?;
    chart.draw_series(
        f.f_hz
            .iter()
            .zip(&f.p)
            .zip(&f.coherence)
            .map(|((&x, p), &c)| Circle::new((x, p.arg().to_degrees()), 2, shade(c))),
    )?;
    chart.draw_series(
        f.f_hz
            .iter()
            .zip(&h)
            .map(|(&x, p)| Circle::new((x, p.arg().to_degrees()), 1, RED.filled())),
    )?;
    root.present()?;
    Ok(())
}

/// The measured sensitivity S and process sensitivity S_P.
fn sensitivities(id: &Identified, path: &Path) -> Plot {
    let f = &id.frf;
    let root = BitMapBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(400);
    let (f0, f1) = (f.f_hz[0], f.f_hz[f.f_hz.len() - 1]);
    for (area, data, what, unit) in [
        (&top, &f.s, "sensitivity S = u/r_exc", "|S| [dB]"),
        (
            &bottom,
            &f.sp,
            "process sensitivity S_P = y/r_exc",
            "|S_P| [dB m/N]",
        ),
    ] {
        let v: Vec<f64> = data.iter().map(|x| db(x.norm())).collect();
        let (lo, hi) = v
            .iter()
            .filter(|m| m.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
                (a.min(m), b.max(m))
            });
        let mut chart = ChartBuilder::on(area)
            .caption(format!("measured {what}"), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d((f0..f1).log_scale(), (lo - 3.0)..(hi + 3.0))?;
        chart
            .configure_mesh()
            .x_desc("f [Hz]")
            .y_desc(unit)
            .draw()?;
        chart.draw_series(LineSeries::new(
            f.f_hz.iter().copied().zip(v.iter().copied()),
            BLUE.stroke_width(2),
        ))?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    //! Self-tuning with the identified model on a stage the shipped model does not describe,
    //! in the in-process simulation: the stage is the perturbed seed-000 plant (m +15 %, f1
    //! −10 %); the law and the tuner's gradients come from the model file the daemon would run.

    use control::ident::frf::TRANSIENT_PERIODS;
    use control::ident::{Multisine, MultisineSpec};
    use control::ismc::IsmcGains;
    use control::ismc::wafer_exchange::WaferExchange;
    use control::law::{Law, Setpoint};
    use control::lti::FixedSs;
    use control::sim::simulate;
    use control::stage::{Disturbance, LinearPlant, Stage, StageConfig, Step};

    use super::*;
    use crate::experiment::{Experiment, LawKnowledge, Measured};
    use crate::tuning::{Tuning, best, config, tune};

    const T: f64 = 1.0 / 5000.0;

    fn stage(plant: FixedSs<8>, t0_s: f64, noise_seed: u64) -> Stage<LinearPlant<8>> {
        Stage::new(
            LinearPlant::new(plant),
            T,
            StageConfig {
                disturbance: Disturbance {
                    force_n: Step::constant(-20.0),
                    output_m: Step::default(),
                },
                noise_std_m: 1e-9,
                noise_seed,
                extra_delay: 0,
                t0_s,
            },
        )
    }

    /// The wafer-exchange experiment of `knowledge`'s law on the true `plant`.
    struct OnStage {
        knowledge: LawKnowledge,
        plant: FixedSs<8>,
        exp: WaferExchange,
    }

    impl Experiment for OnStage {
        fn run(&mut self, gains: IsmcGains) -> Result<Measured, String> {
            let spec = control::any_law::IsmcSpec {
                kappa: gains.kappa(),
                eps: gains.eps(),
                ..self.knowledge.spec
            };
            let mut law = spec.build(&self.knowledge.model).map_err(|e| e.0)?;
            let sched = self.exp.schedule(T);
            let end = sched.end_k() as usize;
            let n = end + self.exp.window_samples(T);
            let mut st = stage(self.plant, -(end as f64) * T, self.exp.noise_seed);
            let tr = simulate(&mut st, &mut law, |k| sched.at(k), n);
            Ok(Measured {
                gains,
                version: 0,
                first_cycle: 0,
                sigma: tr.sliding,
                e: tr.e_m,
                window: end..n,
            })
        }
    }

    /// The identification of the issue on `plant` in simulation, through [`analyse`]: the
    /// trace as the daemon would write it.
    fn identified(plant: FixedSs<8>) -> Identified {
        let model = control::models::seed000();
        let mut law = LawKnowledge::shipped().spec.build(&model).expect("law");
        let mut st = stage(plant, 0.0, 5000);
        let hold = Setpoint::hold(0.0);
        for _ in 0..5000 {
            let m = st.measure();
            let out = law.step(&hold, m.measured_m);
            st.apply(out.u_n);
        }
        let spec = MultisineSpec {
            period_samples: 2500,
            f_lo_hz: 4.0,
            f_hi_hz: 1500.0,
            peak_n: 20.0,
            phases: control::ident::Phases::Random,
            seed: 16,
        };
        let mut player = Multisine::new(spec, T)
            .expect("ms")
            .into_player(TRANSIENT_PERIODS + 32);
        let mut trace = Vec::new();
        while !player.finished() {
            let m = st.measure();
            let exc = player.next_n();
            let out = law.step(&hold, m.measured_m);
            st.apply(out.u_n + exc);
            trace.push(TraceSample {
                cycle: m.k,
                timestamp_ns: 0,
                r_m: 0.0,
                v_mps: 0.0,
                a_mps2: 0.0,
                y_m: m.measured_m,
                e_m: out.error_m,
                sliding: out.sliding,
                u_ff_n: out.u_ff_n,
                u_fb_n: out.u_fb_n,
                u_sw_n: out.u_sw_n,
                u_n: out.u_n + exc,
                gains_version: 0,
                profile_start_cycle: u64::MAX,
                state: ipc_types::ServoState::Enabled as u32,
                flags: trace_flags::EXCITING,
                wake_ns: 0,
                command_delay_ns: 0,
                u_exc_n: exc,
            });
        }
        analyse(&trace, 5000.0, control::models::SEED000_JSON).expect("identified")
    }

    fn least_cost(exp: &mut OnStage) -> f64 {
        let mut least = f64::INFINITY;
        for i in 0..16 {
            for j in 0..12 {
                let kappa = 150.0 * i as f64 / 15.0;
                let eps = 0.001 + (0.02 - 0.001) * j as f64 / 11.0;
                let m = exp.run(IsmcGains::new(kappa, eps).unwrap()).unwrap();
                least = least.min(m.window_error().iter().map(|e| e * e).sum());
            }
        }
        least
    }

    #[test]
    fn self_tuning_with_the_identified_model_reaches_the_least_cost_of_the_perturbed_stage() {
        let mut truth = StageParams::seed000();
        truth.mass_kg *= 1.15;
        truth.f1_hz *= 0.9;
        let plant = FixedSs::<8>::try_from(&truth.plant(T)).unwrap();
        let id = identified(plant);
        assert!((id.fit.params.mass_kg / truth.mass_kg - 1.0).abs() < 0.02);
        let model = StageModelFile::from_json(&id.model_json).expect("model file");
        let mut rows = Vec::new();
        for (what, knowledge) in [
            (
                "identified",
                LawKnowledge {
                    model,
                    spec: LawKnowledge::shipped().spec,
                },
            ),
            ("shipped", LawKnowledge::shipped()),
        ] {
            let mut exp = OnStage {
                knowledge: knowledge.clone(),
                plant,
                exp: WaferExchange::default(),
            };
            let least = least_cost(&mut exp);
            let tuning = Tuning::new(&knowledge, config(0.4).unwrap()).unwrap();
            let start = IsmcGains::new(40.0, 0.02).unwrap();
            let r = tune(&mut exp, tuning, start, 40, |_| {}).unwrap();
            let b = best(&r).expect("a best row").cost;
            eprintln!(
                "perturbed stage, law and tuner on the {what} model: tuned J {b:.4e} m² \
                 ({:+.2} % of the grid's least {least:.4e}; gains {:?})",
                100.0 * (b / least - 1.0),
                best(&r).map(|r| (r.tried.kappa(), r.tried.eps()))
            );
            rows.push((what, b, least));
        }
        let (_, tuned, least) = rows[0];
        assert!(tuned <= 1.05 * least, "identified: {tuned:e} vs {least:e}");
        let (_, shipped_tuned, _) = rows[1];
        eprintln!(
            "tuned with the identified model / tuned with the shipped model: {:.3}",
            tuned / shipped_tuned
        );
    }
}
