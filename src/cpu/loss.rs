//! Losses and reductions to a scalar on the CPU, summed in f64 in a fixed order.

use super::elementwise::sigmoid_scalar;
use rayon::prelude::*;

const CHUNK: usize = 1 << 12;

/// `Σ f(i)` over `0..len` in fixed chunks (deterministic whatever the thread count).
fn sum_by(len: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    let parts: Vec<f64> = (0..len.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| (c * CHUNK..((c + 1) * CHUNK).min(len)).map(&f).sum())
        .collect();
    parts.iter().sum()
}

/// `Σ x`.
pub fn sum(x: &[f32]) -> f32 {
    sum_by(x.len(), |i| x[i] as f64) as f32
}

/// `mean((a − b)²)`.
pub fn mse(a: &[f32], b: &[f32]) -> f32 {
    (sum_by(a.len(), |i| ((a[i] - b[i]) as f64).powi(2)) / a.len() as f64) as f32
}

/// Gradient of [`mse`] with respect to `a`, scaled by the upstream scalar `g`: `2g(a − b)/N`.
pub fn mse_backward(a: &[f32], b: &[f32], g: f32) -> Vec<f32> {
    let k = 2.0 * g / a.len() as f32;
    super::elementwise::zip(a, b, |a, b| k * (a - b))
}

/// One binary cross-entropy term with logits, stable for any |x|:
/// `max(x, 0) − x·t + log(1 + e^−|x|)`.
pub fn bce_term(x: f32, t: f32) -> f64 {
    let x = x as f64;
    x.max(0.0) - x * t as f64 + (-x.abs()).exp().ln_1p()
}

/// `mean(bce(x, t))` for logits `x` and targets `t` in [0, 1].
pub fn bce_with_logits(x: &[f32], t: &[f32]) -> f32 {
    (sum_by(x.len(), |i| bce_term(x[i], t[i])) / x.len() as f64) as f32
}

/// Gradient of [`bce_with_logits`] with respect to `x`, scaled by `g`: `g(σ(x) − t)/N`.
pub fn bce_with_logits_backward(x: &[f32], t: &[f32], g: f32) -> Vec<f32> {
    let k = g / x.len() as f32;
    super::elementwise::zip(x, t, |x, t| k * (sigmoid_scalar(x) - t))
}

/// `mean(|a − b|)`.
pub fn l1(a: &[f32], b: &[f32]) -> f32 {
    (sum_by(a.len(), |i| (a[i] - b[i]).abs() as f64) / a.len() as f64) as f32
}

/// Gradient of [`l1`] with respect to `a`, scaled by `g`: `g·sign(a − b)/N`, 0 where a = b
/// (the subgradient PyTorch takes, and what central differences give there).
pub fn l1_backward(a: &[f32], b: &[f32], g: f32) -> Vec<f32> {
    let k = g / a.len() as f32;
    super::elementwise::zip(a, b, |a, b| {
        let d = a - b;
        if d > 0.0 {
            k
        } else if d < 0.0 {
            -k
        } else {
            0.0
        }
    })
}
