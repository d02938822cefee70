//! Fig. 5 as a picture, for any two parameters: J over the grid as coloured cells (log
//! scale), a line through the origin (ISMC's boundary-layer stability limit), and the
//! tuning paths.

use plotters::prelude::*;

/// The grid: J at every (x_i, y_j).
pub struct Grid<'a> {
    /// x values.
    pub x: &'a [f64],
    /// y values.
    pub y: &'a [f64],
    /// The axes' names with their units.
    pub labels: (&'a str, &'a str),
    /// cost[i][j] at (x_i, y_j), m².
    pub cost: &'a [Vec<f64>],
}

/// A tuning path in the grid's plane.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Path {
    /// The accepted gains, in order (the first is the start).
    pub accepted: Vec<(f64, f64)>,
    /// The rejected tries.
    pub rejected: Vec<(f64, f64)>,
    /// The best gains.
    pub best: Option<(f64, f64)>,
}

/// Cell edges halfway between grid points.
fn edges(v: &[f64], i: usize) -> (f64, f64) {
    let half = |a: usize, b: usize| 0.5 * (v[a] + v[b]);
    let lo = if i == 0 { v[0] } else { half(i - 1, i) };
    let hi = if i + 1 == v.len() {
        v[i]
    } else {
        half(i, i + 1)
    };
    (lo, hi)
}

/// Writes the PNG to `path`; `ratio` draws the line y = x / ratio.
pub fn fig5(
    grid: &Grid<'_>,
    paths: &[Path],
    ratio: Option<f64>,
    title: &str,
    path: &std::path::Path,
) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let finite = grid
        .cost
        .iter()
        .flatten()
        .filter(|c| c.is_finite() && **c > 0.0);
    let (ln_min, ln_max) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &c| {
        (a.min(c.ln()), b.max(c.ln()))
    });
    let span = (ln_max - ln_min).max(1e-12);
    let (k_lo, k_hi) = (grid.x[0], grid.x[grid.x.len() - 1]);
    let (e_lo, e_hi) = (grid.y[0], grid.y[grid.y.len() - 1]);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(k_lo..k_hi, e_lo..e_hi)?;
    chart
        .configure_mesh()
        .x_desc(grid.labels.0)
        .y_desc(grid.labels.1)
        .draw()?;
    for (i, row) in grid.cost.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            let x = if c.is_finite() && c > 0.0 {
                (c.ln() - ln_min) / span
            } else {
                1.0
            };
            // Low cost dark blue, high cost red.
            let colour = HSLColor(0.7 * (1.0 - x), 0.85, 0.3 + 0.3 * x);
            let (k0, k1) = edges(grid.x, i);
            let (e0, e1) = edges(grid.y, j);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(k0, e0), (k1, e1)],
                colour.filled(),
            )))?;
        }
    }
    if let Some(limit) = ratio {
        // ISMC: κ/ε at the boundary-layer stability limit; to its right the loop chatters.
        let line = [(limit * e_lo, e_lo), (limit * e_hi, e_hi)];
        chart.draw_series(DashedLineSeries::new(line, 8, 5, WHITE.stroke_width(2)))?;
    }
    for p in paths {
        // Accepted gains as a line, rejected tries as dots, × the start, ○ the best.
        chart.draw_series(LineSeries::new(p.accepted.clone(), WHITE.stroke_width(2)))?;
        chart.draw_series(
            p.rejected
                .iter()
                .map(|&r| Circle::new(r, 2, WHITE.filled())),
        )?;
        if let Some(&start) = p.accepted.first() {
            chart.draw_series(std::iter::once(Cross::new(start, 8, WHITE.stroke_width(3))))?;
        }
        if let Some(b) = p.best {
            chart.draw_series(std::iter::once(Circle::new(b, 7, WHITE.stroke_width(3))))?;
        }
    }
    root.present()?;
    Ok(())
}
