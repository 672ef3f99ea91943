//! Figures: precision–recall curves and distance-matrix heatmaps, drawn with
//! plotters into a pixel buffer and written as PNG with the `image` crate.
//! Text uses a font embedded in the binary (epaint's Ubuntu Light), so no system
//! font is needed.

use super::distance::Grid;
use super::metrics::PrPoint;
use crate::error::Result;
use crate::plot::render;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use std::path::Path;

/// A precision–recall figure titled `title`: one curve per `(label, points)`.
pub fn pr_curves(path: &Path, title: &str, curves: &[(String, Vec<PrPoint>)]) -> Result<()> {
    let series: Vec<(String, Vec<(f64, f64)>)> =
        curves.iter().map(|(l, pts)| (l.clone(), pts.iter().map(|p| (p.recall, p.precision)).collect())).collect();
    crate::plot::lines(path, (900, 650), title, ("recall", "precision"), (0.0..1.0, 0.0..1.02), &series)
}

/// A heatmap of `grid` (rows: queries, columns: references; NaN cells are left white),
/// colours scaled from its minimum (dark) to its maximum (bright).
pub fn heatmap(path: &Path, grid: &Grid, title: &str) -> Result<()> {
    let (nr, nc) = (grid.queries.len(), grid.references.len());
    let finite = || grid.values.iter().copied().filter(|v| v.is_finite());
    let lo = finite().fold(f32::INFINITY, f32::min);
    let hi = finite().fold(f32::NEG_INFINITY, f32::max);
    let (lo, hi) = if lo < hi { (lo, hi) } else { (lo, lo + 1.0) };
    let last = |v: &[usize]| v.last().map_or(1, |&x| x + 1);
    let (qmax, rmax) = (last(&grid.queries), last(&grid.references));
    // the query axis runs downwards, as in the paper's matrices
    render(path, (760, 720), |root| {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..rmax as f64, qmax as f64..0f64)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("reference frame")
            .y_desc("query frame")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        let edge = |v: &[usize], i: usize, end: usize| if i + 1 < v.len() { v[i + 1] } else { end } as f64;
        let cells = (0..nr).flat_map(|i| (0..nc).map(move |j| (i, j))).filter_map(|(i, j)| {
            let v = grid.values[i * nc + j];
            v.is_finite().then(|| {
                let c = ViridisRGB.get_color_normalized(v, lo, hi);
                let (x0, x1) = (grid.references[j] as f64, edge(&grid.references, j, rmax));
                let (y0, y1) = (grid.queries[i] as f64, edge(&grid.queries, i, qmax));
                Rectangle::new([(x0, y0), (x1, y1)], c.filled())
            })
        });
        chart.draw_series(cells).map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    })
}
