//! `losses.png`: every loss term against the step.

use super::LOSS_COLUMNS;
use crate::error::Result;
use crate::plot::lines;
use std::path::Path;

/// Draws the rows of `losses.csv` (step, terms in [`LOSS_COLUMNS`] order).
pub fn losses_png(path: &Path, rows: &[(u64, Vec<f32>)]) -> Result<()> {
    let last = rows.last().map_or(1, |r| r.0).max(1) as f64;
    let top = rows.iter().flat_map(|r| r.1.iter().copied()).filter(|v| v.is_finite()).fold(0.1f32, f32::max) as f64;
    let series: Vec<(String, Vec<(f64, f64)>)> = LOSS_COLUMNS
        .iter()
        .enumerate()
        .map(|(k, name)| (name.to_string(), rows.iter().map(|r| (r.0 as f64, r.1[k] as f64)).collect()))
        .collect();
    lines(path, (900, 560), "Training losses", ("step", "loss"), (0.0..last, 0.0..top * 1.05), &series)
}
