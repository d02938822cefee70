//! Seed 000, Fig. 6: PD, PID and SMC (κ = 100, ε = 0.005) on one wafer-exchange move with a
//! constant disturbance. Prints J, the overshoot and the final error per mode, the stability
//! limit of κ/ε inside the boundary layer, and writes out/ismc_modes.png.
//!
//! `cargo run --release -p control --example ismc_modes [-- --json]`

use control::any_law::IsmcSpec;
use control::ismc::stability::boundary_layer_gain_limit;
use control::ismc::wafer_exchange::{Run, WaferExchange};
use control::ismc::{Derivative, IsmcMode};
use control::lti::loop_margins;
use control::models::seed000;
use plotters::prelude::*;
use serde_json::json;

const KAPPA: f64 = 100.0;
const EPS: f64 = 0.005;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let json_out = args.iter().any(|a| a == "--json");
    let derivative = match args
        .iter()
        .position(|a| a == "--derivative")
        .map(|i| args.get(i + 1).map(String::as_str))
    {
        None => Derivative::Bdf2,
        Some(Some("backward")) => Derivative::Backward,
        Some(Some("bdf2")) => Derivative::Bdf2,
        Some(other) => {
            return Err(format!("--derivative takes backward or bdf2, got {other:?}").into());
        }
    };
    let model = seed000();
    let exp = WaferExchange::default();

    let modes = [
        ("pd", IsmcMode::Pd),
        ("pid", IsmcMode::Pid),
        ("smc", IsmcMode::Smc),
    ];
    let runs: Vec<(&str, Run)> = modes
        .iter()
        .map(|&(name, mode)| {
            let spec = IsmcSpec {
                mode,
                kappa: KAPPA,
                eps: EPS,
                ff_delay: 3,
                derivative,
            };
            let mut law = spec.build(&model).expect("valid gains");
            (name, exp.run(&model, &mut law))
        })
        .collect();

    let open = model.plant().series(&model.controller())?;
    let margins = loop_margins(&open, 0.5).ok_or("no crossover")?;
    let limit = |form| {
        boundary_layer_gain_limit(
            &model.plant(),
            &model.controller(),
            model.mass_kg(),
            form,
            1e9,
        )
    };
    let (lim_bd, lim_bdf2) = (limit(Derivative::Backward)?, limit(Derivative::Bdf2)?);
    let lim_bd = lim_bd
        .ok_or("no stable boundary-layer gain")?
        .max_kappa_over_eps;
    let lim_bdf2 = lim_bdf2
        .ok_or("no stable boundary-layer gain (BDF2)")?
        .max_kappa_over_eps;

    if json_out {
        let modes: serde_json::Map<String, serde_json::Value> = runs
            .iter()
            .map(|(name, run)| {
                let v = json!({"cost": run.cost(), "overshoot_m": run.overshoot_m(), "final_error_m": run.final_error_m()});
                (name.to_string(), v)
            })
            .collect();
        let out = json!({
            "kappa": KAPPA, "eps": EPS, "modes": modes,
            "kappa_over_eps_limit": {"backward": lim_bd, "bdf2": lim_bdf2},
            "loop": margins, "experiment": exp,
        });
        println!("{out}");
    } else {
        println!(
            "Seed 000, Fig. 6: wafer exchange, {} m move, f_d = {} N, κ = {KAPPA} N, ε = {EPS} m/s",
            exp.distance_m, exp.force_disturbance_n
        );
        println!(
            "window t ∈ [0, {}] s after the end of the move\n",
            exp.window_s
        );
        println!(
            "{:<5} {:>14} {:>16} {:>18} {:>14}",
            "mode", "J = Σe² [m²]", "overshoot [µm]", "final error [µm]", "max|e| [µm]"
        );
        for (name, run) in &runs {
            let max = run
                .window_error()
                .iter()
                .map(|e| e.abs())
                .fold(0.0, f64::max);
            println!(
                "{:<5} {:>14.4e} {:>16.4} {:>18.4} {:>14.4}",
                name,
                run.cost(),
                run.overshoot_m() * 1e6,
                run.final_error_m() * 1e6,
                max * 1e6
            );
        }
        println!(
            "\nlinear loop P·C_fb: crossover {:.2} Hz, phase margin {:.1}°, gain margin {:.1} dB at {:.1} Hz, |S| peak {:.1} dB",
            margins.crossover_hz,
            margins.phase_margin_deg,
            margins.gain_margin_db,
            margins.phase_crossover_hz,
            margins.sensitivity_peak_db
        );
        println!(
            "κ/ε inside the boundary layer is stable below {:.0} N·s/m (backward difference), {:.0} N·s/m (BDF2); the example uses {:.0}",
            lim_bd,
            lim_bdf2,
            KAPPA / EPS
        );
    }
    plot(&runs, "out/ismc_modes.png")?;
    if !json_out {
        println!("wrote out/ismc_modes.png");
    }
    Ok(())
}

fn plot(runs: &[(&str, Run)], path: &str) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all("out")?;
    let trace = &runs[0].1.trace;
    let from = trace.index_at(-0.3);
    let t = &trace.t_s[from..];
    let e_max = runs
        .iter()
        .flat_map(|(_, r)| r.trace.e_m[from..].iter())
        .map(|e| e.abs() * 1e6)
        .fold(0.0, f64::max);
    let a_max = trace.a_mps2.iter().map(|a| a.abs()).fold(0.0, f64::max);
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Seed 000 Fig. 6: error in PD, PID and SMC mode (κ = 100, ε = 0.005)",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(t[0]..t[t.len() - 1], -e_max * 1.1..e_max * 1.1)?;
    chart
        .configure_mesh()
        .x_desc("t [s] (0 = end of move)")
        .y_desc("e [µm]")
        .draw()?;
    let colours = [BLUE, RED, GREEN];
    for ((name, run), colour) in runs.iter().zip(colours) {
        let pts = t
            .iter()
            .zip(&run.trace.e_m[from..])
            .map(|(&t, &e)| (t, e * 1e6));
        chart
            .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
            .label(name.to_uppercase())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    let scale = e_max / a_max;
    let acc = t
        .iter()
        .zip(&trace.a_mps2[from..])
        .map(|(&t, &a)| (t, a * scale));
    chart
        .draw_series(DashedLineSeries::new(acc, 6, 4, BLACK.stroke_width(1)))?
        .label("scaled acceleration setpoint")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
