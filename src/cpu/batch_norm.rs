//! Batch normalisation over `x: [n, c, hw]` on the CPU.
//!
//! Statistics are two-pass in f64 (mean, then squared deviations), so an input
//! with a large mean keeps its variance. `saved` holds per channel the mean and
//! 1/σ that normalised the input: `[2·c]` as `[mean_0, invstd_0, mean_1, …]`.

use crate::shape::{BatchNorm2d, BnGeom, Mode};
use rayon::prelude::*;

/// Per-channel (mean, invstd) and the running-statistics update of training mode.
///
/// Train: batch mean and biased variance; `running_*` become
/// `(1 − momentum)·running + momentum·batch` with the unbiased variance.
/// Eval: the running statistics, left unchanged.
pub fn stats(
    g: &BnGeom,
    x: &[f32],
    running_mean: &mut [f32],
    running_var: &mut [f32],
    p: &BatchNorm2d,
    mode: Mode,
) -> Vec<f32> {
    let m = g.count() as f64;
    let per_channel: Vec<(f64, f64)> = (0..g.c)
        .into_par_iter()
        .map(|c| {
            if mode == Mode::Eval {
                return (running_mean[c] as f64, running_var[c] as f64);
            }
            let planes = || (0..g.n).flat_map(move |i| x[(i * g.c + c) * g.hw..][..g.hw].iter());
            let mean = planes().map(|&v| v as f64).sum::<f64>() / m;
            let var = planes().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / m;
            (mean, var)
        })
        .collect();
    let mut saved = vec![0.0f32; 2 * g.c];
    for (c, &(mean, var)) in per_channel.iter().enumerate() {
        saved[2 * c] = mean as f32;
        saved[2 * c + 1] = (1.0 / (var + p.eps as f64).sqrt()) as f32;
        if mode == Mode::Train {
            let mo = p.momentum as f64;
            running_mean[c] = ((1.0 - mo) * running_mean[c] as f64 + mo * mean) as f32;
            let unbiased = var * m / (m - 1.0);
            running_var[c] = ((1.0 - mo) * running_var[c] as f64 + mo * unbiased) as f32;
        }
    }
    saved
}

/// `y = (x − mean)·invstd·γ + β` with `saved` from [`stats`].
pub fn apply(g: &BnGeom, x: &[f32], saved: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(g.hw).zip(x.par_chunks(g.hw)).enumerate().for_each(|(i, (yp, xp))| {
        let c = i % g.c;
        let (mean, inv) = (saved[2 * c], saved[2 * c + 1]);
        let (scale, shift) = (inv * gamma[c], beta[c]);
        yp.iter_mut().zip(xp).for_each(|(y, &x)| *y = (x - mean) * scale + shift);
    });
    y
}

/// Gradients `(dx, dγ, dβ)` of batch norm given upstream `dy`.
///
/// Train: `dx = γ·invstd·(dy − mean(dy) − x̂·mean(dy·x̂))`; eval: `dx = γ·invstd·dy`
/// (the running statistics are constants).
pub fn backward(
    g: &BnGeom,
    x: &[f32],
    dy: &[f32],
    saved: &[f32],
    gamma: &[f32],
    mode: Mode,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let sums: Vec<(f64, f64)> = (0..g.c)
        .into_par_iter()
        .map(|c| {
            let (mean, inv) = (saved[2 * c] as f64, saved[2 * c + 1] as f64);
            let (mut sdy, mut sdyxh) = (0.0f64, 0.0f64);
            for i in 0..g.n {
                let o = (i * g.c + c) * g.hw;
                for (&xv, &d) in x[o..o + g.hw].iter().zip(&dy[o..o + g.hw]) {
                    sdy += d as f64;
                    sdyxh += d as f64 * (xv as f64 - mean) * inv;
                }
            }
            (sdy, sdyxh)
        })
        .collect();
    let m = g.count() as f32;
    let mut dx = vec![0.0f32; x.len()];
    dx.par_chunks_mut(g.hw).enumerate().for_each(|(i, dp)| {
        let c = i % g.c;
        let (mean, inv) = (saved[2 * c], saved[2 * c + 1]);
        let o = i * g.hw;
        let (mdy, mdyxh) = match mode {
            Mode::Train => ((sums[c].0 as f32) / m, (sums[c].1 as f32) / m),
            Mode::Eval => (0.0, 0.0),
        };
        let k = gamma[c] * inv;
        for (j, d) in dp.iter_mut().enumerate() {
            let xh = (x[o + j] - mean) * inv;
            *d = k * (dy[o + j] - mdy - xh * mdyxh);
        }
    });
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dx, dgamma, dbeta)
}
