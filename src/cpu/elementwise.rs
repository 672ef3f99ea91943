//! Elementwise ops on the CPU: add, tanh, sigmoid and their backward passes,
//! gradient accumulation, and broadcasting a scalar.

use rayon::prelude::*;

const CHUNK: usize = 1 << 14;

/// Applies `f` to every element of `x`.
pub fn map(x: &[f32], f: impl Fn(f32) -> f32 + Sync) -> Vec<f32> {
    let mut y = super::pool::take(x.len());
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| {
        y.iter_mut().zip(x).for_each(|(y, &x)| *y = f(x));
    });
    y
}

/// Applies `f` to every pair of elements of `a` and `b` (same length).
pub fn zip(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32 + Sync) -> Vec<f32> {
    let mut y = super::pool::take(a.len());
    y.par_chunks_mut(CHUNK).zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK))).for_each(|(y, (a, b))| {
        for ((y, &a), &b) in y.iter_mut().zip(a).zip(b) {
            *y = f(a, b);
        }
    });
    y
}

/// `a + b`.
pub fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
    zip(a, b, |a, b| a + b)
}

/// `acc += x` (gradient accumulation).
pub fn add_assign(acc: &mut [f32], x: &[f32]) {
    acc.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(a, x)| {
        a.iter_mut().zip(x).for_each(|(a, &x)| *a += x);
    });
}

/// `tanh(x)`.
pub fn tanh(x: &[f32]) -> Vec<f32> {
    map(x, f32::tanh)
}

/// Gradient of tanh from its output: `dx = dy·(1 − y²)`.
pub fn tanh_backward(y: &[f32], dy: &[f32]) -> Vec<f32> {
    zip(y, dy, |y, d| d * (1.0 - y * y))
}

/// The logistic function, `1 / (1 + e^−x)`, computed without overflow for large |x|.
pub fn sigmoid_scalar(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// `sigmoid(x)`.
pub fn sigmoid(x: &[f32]) -> Vec<f32> {
    map(x, sigmoid_scalar)
}

/// Gradient of sigmoid from its output: `dx = dy·y·(1 − y)`.
pub fn sigmoid_backward(y: &[f32], dy: &[f32]) -> Vec<f32> {
    zip(y, dy, |y, d| d * y * (1.0 - y))
}

/// `len` copies of `alpha·s` (the backward of a sum or mean to scalar `s`).
pub fn broadcast(s: f32, alpha: f32, len: usize) -> Vec<f32> {
    vec![alpha * s; len]
}
