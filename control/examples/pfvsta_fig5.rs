//! Seed 002, Fig. 5: CGSTA, VGSTA (LVGSTA), IFVSTA and PFVSTA with the gains of Table I
//! in acceleration phases, on the true plant (K = 3.9124, Tv = 1.092) with the nominal
//! K̄ = 4, T̄v = 1 in the laws and white measurement noise. Prints the RMS and MAX of
//! e = p − r per acceleration level, writes out/pfvsta_fig5_<rate>.png: the reference
//! accelerations (a1), (a2) above the errors (b1), (b2).
//!
//! The text gives no numbers for the accelerations of Fig. 5 (a1), (a2), only that the
//! errors grow with the acceleration and that the phases are those of a wafer stage
//! (under 0.1 s). Read here as two runs of the same pulse train at two levels, LOW_MPS2
//! and the scan's peak of 10 m/s²: rest, then +A for PULSE_S and −A for PULSE_S (back at
//! rest), a pause, and the same the other way, so both signs and the 0.1 s after each
//! acceleration phase are seen.
//!
//! `cargo run --release -p control --example pfvsta_fig5 -- [--rate 10000|5000] [--noise-m SIGMA]`

// Each example reads only the flags it takes.
#[allow(dead_code)]
#[path = "common/args.rs"]
mod args;

use control::Setpoint;
use control::models::seed002;
use control::scan::ErrorStats;
use control::sim::{Trace, simulate};
use control::stage::{Stage, StageConfig};
use plotters::prelude::*;

const OUT_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../out");
const ORDER: [&str; 4] = ["CGSTA", "LVGSTA", "IFVSTA", "PFVSTA"];
/// The lower acceleration level (a1), m/s²; (a2) is the scan's 10 m/s².
const LOW_MPS2: f64 = 5.0;
const HIGH_MPS2: f64 = 10.0;
/// Rest before the first pulse and between the two pairs, s.
const REST_S: f64 = 0.1;
/// Length of one acceleration pulse, s.
const PULSE_S: f64 = 0.05;

/// The pulse train at level `accel_mps2`: piecewise-constant acceleration, integrated
/// exactly, as the paper designs the acceleration and integrates it.
struct Pulses {
    /// (start time s, acceleration m/s²) of each segment; the last lasts forever.
    segments: Vec<(f64, f64)>,
}

impl Pulses {
    fn new(accel_mps2: f64) -> Self {
        let a = accel_mps2;
        let plan = [
            (REST_S, 0.0),
            (PULSE_S, a),
            (PULSE_S, -a),
            (REST_S, 0.0),
            (PULSE_S, -a),
            (PULSE_S, a),
            (REST_S, 0.0),
        ];
        let mut t = 0.0;
        let segments = plan
            .iter()
            .map(|&(len, acc)| {
                let seg = (t, acc);
                t += len;
                seg
            })
            .collect();
        Self { segments }
    }

    fn duration_s(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.0 + REST_S)
    }

    fn at(&self, t_s: f64) -> Setpoint {
        let (mut p, mut v) = (0.0, 0.0);
        for (i, &(start, acc)) in self.segments.iter().enumerate() {
            let end = self.segments.get(i + 1).map_or(f64::INFINITY, |s| s.0);
            // Boundaries on a sample belong to the segment after them (1 ns of rounding).
            if t_s + 1e-9 < end {
                let dt = t_s - start;
                return Setpoint {
                    position_m: p + v * dt + 0.5 * acc * dt * dt,
                    velocity_mps: v + acc * dt,
                    accel_mps2: acc,
                };
            }
            let dt = end - start;
            p += v * dt + 0.5 * acc * dt * dt;
            v += acc * dt;
        }
        Setpoint::hold(p)
    }
}

fn main() {
    if let Err(e) = run() {
        eprintln!("pfvsta_fig5: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args = args::parse(&["--rate", "--noise-m"])?;
    let model = seed002();
    let period_s = 1.0 / args.rate_hz;
    println!(
        "Seed 002, Fig. 5: Table I gains, acceleration pulses of {PULSE_S} s at {LOW_MPS2} and {HIGH_MPS2} m/s², \
         {} Hz, noise σ = {:.0e} m; e = p − r in µm",
        args.rate_hz, args.noise_std_m
    );
    println!(
        "{:<8} {:>10} {:>10} {:>10} {:>10}",
        "law", "rms a1", "max a1", "rms a2", "max a2"
    );
    let levels = [Pulses::new(LOW_MPS2), Pulses::new(HIGH_MPS2)];
    let mut runs: Vec<(&str, [Trace; 2])> = Vec::new();
    for name in ORDER {
        let spec = model
            .table1_printed
            .get(name)
            .ok_or(format!("no Table I gains for {name}"))?;
        let mut traces = Vec::new();
        for pulses in &levels {
            let config = StageConfig {
                noise_std_m: args.noise_std_m,
                noise_seed: 5,
                ..StageConfig::default()
            };
            let mut stage = Stage::new(model.plant(period_s)?, period_s, config);
            let n = (pulses.duration_s() / period_s).round() as usize;
            let mut law = spec.build(period_s, None)?;
            traces.push(simulate(
                &mut stage,
                &mut law,
                |k| pulses.at(k as f64 * period_s),
                n,
            ));
        }
        let stats: Vec<ErrorStats> = traces
            .iter()
            .map(|t| ErrorStats::of(true_error(t)))
            .collect();
        println!(
            "{name:<8} {:>10.4} {:>10.4} {:>10.4} {:>10.4}",
            stats[0].rms_m * 1e6,
            stats[0].max_m * 1e6,
            stats[1].rms_m * 1e6,
            stats[1].max_m * 1e6
        );
        let [a, b]: [Trace; 2] = traces.try_into().map_err(|_| "two levels")?;
        runs.push((name, [a, b]));
    }
    let path = format!("{OUT_DIR}/pfvsta_fig5_{}.png", args.rate_hz as u64);
    plot(&runs, &path)?;
    println!("wrote {path}");
    Ok(())
}

/// e = p − r of the paper, from the true position.
fn true_error(t: &Trace) -> impl Iterator<Item = f64> + '_ {
    t.y_m.iter().zip(&t.r_m).map(|(y, r)| y - r)
}

/// Per column (a1/b1, a2/b2): the acceleration, then one panel per law on its own scale,
/// since the errors differ by four orders of magnitude between the laws.
fn plot(runs: &[(&str, [Trace; 2])], path: &str) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(OUT_DIR)?;
    let root = BitMapBackend::new(path, (1400, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let colours = [RED, BLUE, MAGENTA, GREEN];
    for (level, column) in root.split_evenly((1, 2)).iter().enumerate() {
        let panels = column.split_evenly((runs.len() + 1, 1));
        let first = &runs[0].1[level];
        let (t0, t1) = (first.t_s[0], first.t_s[first.t_s.len() - 1]);
        let mut chart = ChartBuilder::on(&panels[0])
            .margin(4)
            .caption(
                format!("(a{}) reference acceleration", level + 1),
                ("sans-serif", 15),
            )
            .x_label_area_size(18)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, -11.0..11.0)?;
        chart
            .configure_mesh()
            .y_desc("r̈ [m/s²]")
            .y_labels(5)
            .draw()?;
        chart.draw_series(LineSeries::new(
            first.t_s.iter().copied().zip(first.a_mps2.iter().copied()),
            BLACK.stroke_width(1),
        ))?;
        for (((name, traces), panel), colour) in runs.iter().zip(&panels[1..]).zip(colours) {
            let tr = &traces[level];
            let lim = true_error(tr)
                .map(f64::abs)
                .filter(|e| e.is_finite())
                .fold(1e-9, f64::max)
                * 1e6;
            let mut chart = ChartBuilder::on(panel)
                .margin(4)
                .x_label_area_size(18)
                .y_label_area_size(60)
                .build_cartesian_2d(t0..t1, -lim * 1.05..lim * 1.05)?;
            chart.configure_mesh().y_desc("e [µm]").y_labels(4).draw()?;
            let pts = tr.t_s.iter().copied().zip(true_error(tr).map(|e| e * 1e6));
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(1)))?
                .label(format!("(b{}) {name}", level + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}
