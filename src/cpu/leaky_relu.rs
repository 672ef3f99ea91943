//! Leaky ReLU on the CPU: `y = x` for `x > 0`, else `slope·x`; ReLU is slope 0.

use rayon::prelude::*;

const CHUNK: usize = 1 << 14;

/// Forward over any shape.
pub fn forward(x: &[f32], slope: f32) -> Vec<f32> {
    let mut y = super::pool::take(x.len());
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        y.iter_mut().zip(x).for_each(|(y, &x)| *y = if x > 0.0 { x } else { slope * x });
    });
    y
}

/// Backward: `dx = dy` where `x > 0`, else `slope·dy` (so the derivative at 0 is `slope`).
pub fn backward(x: &[f32], dy: &[f32], slope: f32) -> Vec<f32> {
    let mut dx = super::pool::take(x.len());
    dx.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK))).for_each(|(d, (x, dy))| {
        for ((d, &x), &g) in d.iter_mut().zip(x).zip(dy) {
            *d = if x > 0.0 { g } else { slope * g };
        }
    });
    dx
}
