//! Batch normalisation over `x: [n, c, hw]` on the CPU.
//!
//! Statistics are two-pass in f64 (mean, then squared deviations), so an input
//! with a large mean keeps its variance. `saved` holds per channel the mean and 1/σ that normalised the input: `[2·c]` as
//! `[mean_0, invstd_0, mean_1, …]`.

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
            // the values of channel c in order, plane by plane, in one sequential f64 sum
            let (mut sum, mut sq) = (0.0f64, 0.0f64);
            for i in 0..g.n {
                sum = x[(i * g.c + c) * g.hw..][..g.hw].iter().fold(sum, |s, &v| s + v as f64);
            }
            let mean = sum / m;
            for i in 0..g.n {
                sq = x[(i * g.c + c) * g.hw..][..g.hw].iter().fold(sq, |s, &v| s + (v as f64 - mean).powi(2));
            }
            let var = sq / m;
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
    apply_act(g, x, saved, gamma, beta, None)
}

/// [`apply`], then leaky ReLU with `slope` when given, in the same pass: the same f32
/// operations as the two ops one after the other, so the same bits.
pub fn apply_act(g: &BnGeom, x: &[f32], saved: &[f32], gamma: &[f32], beta: &[f32], slope: Option<f32>) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(g.hw).zip(x.par_chunks(g.hw)).enumerate().for_each(|(i, (yp, xp))| {
        let c = i % g.c;
        let (mean, inv) = (saved[2 * c], saved[2 * c + 1]);
        let (scale, shift) = (inv * gamma[c], beta[c]);
        match slope {
            None => yp.iter_mut().zip(xp).for_each(|(y, &x)| *y = (x - mean) * scale + shift),
            Some(a) => yp.iter_mut().zip(xp).for_each(|(y, &x)| {
                let v = (x - mean) * scale + shift;
                *y = if v > 0.0 { v } else { a * v };
            }),
        }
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
    backward_act(g, x, dy, None, saved, gamma, mode)
}

/// [`backward`] of batch norm followed by leaky ReLU: with `act = Some((y, slope))`, `y` the
/// activation's output, the upstream gradient is first `y > 0 ? dy : slope·dy` (the leaky
/// ReLU backward; for slope ≥ 0, `y > 0` exactly when its input is), computed on the fly
/// in both passes instead of stored: the same bits as the two backward ops in turn.
pub fn backward_act(
    g: &BnGeom,
    x: &[f32],
    dy: &[f32],
    act: Option<(&[f32], f32)>,
    saved: &[f32],
    gamma: &[f32],
    mode: Mode,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    // one monomorphic copy per case, so the inner loops carry no branch on `act`
    match act {
        None => backward_with(g, x, |o| dy[o], saved, gamma, mode),
        Some((y, a)) => backward_with(g, x, |o| if y[o] > 0.0 { dy[o] } else { a * dy[o] }, saved, gamma, mode),
    }
}

/// [`backward_act`] with the upstream gradient of element `o` given by `grad(o)`.
fn backward_with(
    g: &BnGeom,
    x: &[f32],
    grad: impl Fn(usize) -> f32 + Sync,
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
                for (j, &xv) in x[o..o + g.hw].iter().enumerate() {
                    let d = grad(o + j) as f64;
                    sdy += d;
                    sdyxh += d * (xv as f64 - mean) * inv;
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
            *d = k * (grad(o + j) - mdy - xh * mdyxh);
        }
    });
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dx, dgamma, dbeta)
}
