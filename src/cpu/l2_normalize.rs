//! Row-wise L2 normalisation on the CPU: `x: [N, D]` to `y = x / max(‖x_row‖, eps)`
//! (PyTorch's `F.normalize(x, dim=1, eps)`), forward and backward, one rayon task per row.
//!
//! Norms and dot products are summed in f64, in column order, so the result does not
//! depend on the thread count. `eps > 0` keeps a zero row finite: it stays 0, and its
//! gradient is `g / eps` (the clamped norm is a constant there).

use rayon::prelude::*;

/// `‖row‖` in f64.
fn norm(row: &[f32]) -> f64 {
    row.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt()
}

/// `y = x / max(‖x_row‖, eps)`; x: `[N, D]` given as rows of `d`.
pub fn forward(x: &[f32], d: usize, eps: f32) -> Vec<f32> {
    let mut y = super::pool::take(x.len());
    y.par_chunks_mut(d).zip(x.par_chunks(d)).for_each(|(y, x)| {
        let inv = 1.0 / norm(x).max(eps as f64);
        y.iter_mut().zip(x).for_each(|(y, &x)| *y = (x as f64 * inv) as f32);
    });
    y
}

/// Gradient of [`forward`] for upstream `g: [N, D]`: with `n = ‖x_row‖`,
/// `dx = (g − y·(g·y)) / n` where `n ≥ eps` (as PyTorch's `clamp_min`, whose gradient
/// passes at the bound), else `g / eps`.
pub fn backward(x: &[f32], g: &[f32], d: usize, eps: f32) -> Vec<f32> {
    let mut dx = super::pool::take(x.len());
    dx.par_chunks_mut(d).zip(x.par_chunks(d).zip(g.par_chunks(d))).for_each(|(dx, (x, g))| {
        let n = norm(x);
        if n >= eps as f64 {
            let inv = 1.0 / n;
            let gx = x.iter().zip(g).map(|(&x, &g)| x as f64 * g as f64).sum::<f64>();
            // g·y / n = (g·x) / n²
            let k = gx * inv * inv;
            for ((dx, &x), &g) in dx.iter_mut().zip(x).zip(g) {
                *dx = ((g as f64 - x as f64 * k) * inv) as f32;
            }
        } else {
            let inv = 1.0 / eps as f64;
            dx.iter_mut().zip(g).for_each(|(dx, &g)| *dx = (g as f64 * inv) as f32);
        }
    });
    dx
}
