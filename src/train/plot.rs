//! `losses.png`: every loss term against the step.

use super::LOSS_COLUMNS;
use crate::error::Result;
use crate::plot::render;
use plotters::prelude::*;
use std::path::Path;

/// Draws the rows of `losses.csv` (step, terms in [`LOSS_COLUMNS`] order).
pub fn losses_png(path: &Path, rows: &[(u64, Vec<f32>)]) -> Result<()> {
    let last = rows.last().map_or(1, |r| r.0).max(1);
    let top = rows.iter().flat_map(|r| r.1.iter().copied()).filter(|v| v.is_finite()).fold(0.1f32, f32::max) * 1.05;
    render(path, (900, 560), |root| {
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Training losses", ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0u64..last, 0f32..top)
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("loss")
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|e| e.to_string())?;
        for (k, name) in LOSS_COLUMNS.iter().enumerate() {
            let colour = Palette99::pick(k).to_rgba();
            chart
                .draw_series(LineSeries::new(rows.iter().map(|r| (r.0, r.1[k])), colour.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())
    })
}
