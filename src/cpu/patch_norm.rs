//! Differentiable patch normalisation on the CPU over `x: [N, C, H, W]`.
//!
//! Each (n, c) plane is split into `patch × patch` cells from the top-left corner
//! (the last row and column of cells are smaller when H or W is not a multiple of
//! `patch`, as SeqSLAM's `patch_normalise`), and each cell becomes
//! `(x − μ)/sqrt(σ² + eps)` with its own mean and biased variance. `eps > 0` keeps
//! a constant cell finite (it becomes 0) and the gradient bounded; as eps → 0 it is
//! SeqSLAM's normalisation. The backward is layer norm's over each cell.

use rayon::prelude::*;

/// The cells of an `h × w` plane: `(y0, y1, x0, x1)` row-major.
pub fn cells(h: usize, w: usize, patch: usize) -> impl Iterator<Item = (usize, usize, usize, usize)> {
    (0..h.div_ceil(patch)).flat_map(move |cy| {
        (0..w.div_ceil(patch)).map(move |cx| {
            let (y0, x0) = (cy * patch, cx * patch);
            (y0, (y0 + patch).min(h), x0, (x0 + patch).min(w))
        })
    })
}

/// Mean and `1/sqrt(σ² + eps)` of one cell, two-pass in f64.
fn cell_stats(p: &[f32], w: usize, cell: (usize, usize, usize, usize), eps: f32) -> (f64, f64) {
    let (y0, y1, x0, x1) = cell;
    let m = ((y1 - y0) * (x1 - x0)) as f64;
    let rows = || (y0..y1).flat_map(move |i| p[i * w + x0..i * w + x1].iter().map(|&v| v as f64));
    let mean = rows().sum::<f64>() / m;
    let var = rows().map(|v| (v - mean) * (v - mean)).sum::<f64>() / m;
    (mean, 1.0 / (var + eps as f64).sqrt())
}

/// `y = (x − μ)/sqrt(σ² + eps)` per cell; x: `[N, C, H, W]` given as planes of `h × w`.
pub fn forward(x: &[f32], h: usize, w: usize, patch: usize, eps: f32) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).for_each(|(yp, xp)| {
        for cell in cells(h, w, patch) {
            let (mean, inv) = cell_stats(xp, w, cell, eps);
            let (y0, y1, x0, x1) = cell;
            for i in y0..y1 {
                for j in x0..x1 {
                    yp[i * w + j] = ((xp[i * w + j] as f64 - mean) * inv) as f32;
                }
            }
        }
    });
    y
}

/// Gradient of [`forward`] for upstream `g`: per cell, with `x̂ = (x − μ)·inv`,
/// `gx = inv·(g − mean(g) − x̂·mean(g·x̂))`.
pub fn backward(x: &[f32], g: &[f32], h: usize, w: usize, patch: usize, eps: f32) -> Vec<f32> {
    let mut gx = vec![0.0f32; x.len()];
    gx.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).zip(g.par_chunks(h * w)).for_each(|((dp, xp), gp)| {
        for cell in cells(h, w, patch) {
            let (mean, inv) = cell_stats(xp, w, cell, eps);
            let (y0, y1, x0, x1) = cell;
            let m = ((y1 - y0) * (x1 - x0)) as f64;
            let (mut sg, mut sgx) = (0.0f64, 0.0f64);
            for i in y0..y1 {
                for j in x0..x1 {
                    let k = i * w + j;
                    sg += gp[k] as f64;
                    sgx += gp[k] as f64 * (xp[k] as f64 - mean) * inv;
                }
            }
            let (mg, mgx) = (sg / m, sgx / m);
            for i in y0..y1 {
                for j in x0..x1 {
                    let k = i * w + j;
                    let xh = (xp[k] as f64 - mean) * inv;
                    dp[k] = (inv * (gp[k] as f64 - mg - xh * mgx)) as f32;
                }
            }
        }
    });
    gx
}
