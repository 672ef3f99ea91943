//! Elementwise ops on the CPU: add, tanh, sigmoid and their backward passes,
//! gradient accumulation, and broadcasting a scalar.
//!
//! The training step's hot ones (add, gradient accumulation, the tanh and sigmoid
//! backward passes) are `multiversion!` chunk kernels, so they run the widest vector
//! path; [`map`] and [`zip`] take any closure and run the baseline's 4 lanes.

use super::simd::multiversion;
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

/// Which two-input kernel [`zip_kernel`] runs.
#[derive(Clone, Copy)]
enum Kernel {
    /// `a + b`
    Add,
    /// `b·(1 − a²)`: tanh's backward from its output `a`
    TanhBackward,
    /// `b·a·(1 − a)`: sigmoid's backward from its output `a`
    SigmoidBackward,
}

multiversion! {
    /// `y[i] = kernel(a[i], b[i])`.
    fn zip_chunk / zip_chunk_on(kernel: Kernel, a: &[f32], b: &[f32], y: &mut [f32]) {
        let it = y.iter_mut().zip(a).zip(b);
        match kernel {
            Kernel::Add => it.for_each(|((y, &a), &b)| *y = a + b),
            Kernel::TanhBackward => it.for_each(|((y, &a), &b)| *y = b * (1.0 - a * a)),
            Kernel::SigmoidBackward => it.for_each(|((y, &a), &b)| *y = b * a * (1.0 - a)),
        }
    }
}

multiversion! {
    /// `acc[i] += x[i]`.
    fn add_assign_chunk / add_assign_chunk_on(acc: &mut [f32], x: &[f32]) {
        acc.iter_mut().zip(x).for_each(|(a, &x)| *a += x);
    }
}

/// [`zip`] with a [`Kernel`].
fn zip_kernel(kernel: Kernel, a: &[f32], b: &[f32]) -> Vec<f32> {
    let mut y = super::pool::take(a.len());
    y.par_chunks_mut(CHUNK)
        .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
        .for_each(|(y, (a, b))| zip_chunk(kernel, a, b, y));
    y
}

/// `a + b`.
pub fn add(a: &[f32], b: &[f32]) -> Vec<f32> {
    zip_kernel(Kernel::Add, a, b)
}

/// `acc += x` (gradient accumulation).
pub fn add_assign(acc: &mut [f32], x: &[f32]) {
    acc.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(a, x)| add_assign_chunk(a, x));
}

/// `tanh(x)`.
pub fn tanh(x: &[f32]) -> Vec<f32> {
    map(x, f32::tanh)
}

/// Gradient of tanh from its output: `dx = dy·(1 − y²)`.
pub fn tanh_backward(y: &[f32], dy: &[f32]) -> Vec<f32> {
    zip_kernel(Kernel::TanhBackward, y, dy)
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
    zip_kernel(Kernel::SigmoidBackward, y, dy)
}

/// `len` copies of `alpha·s` (the backward of a sum or mean to scalar `s`).
pub fn broadcast(s: f32, alpha: f32, len: usize) -> Vec<f32> {
    vec![alpha * s; len]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// Every compiled copy gives the scalar formulas' bits, at lengths below, at and past
    /// the vector widths.
    #[test]
    fn every_isa_copy_gives_the_formulas_bits() {
        for len in LENGTHS {
            let (a, b): (Vec<f32>, Vec<f32>) = (values(len, 0), values(len, 1).iter().map(|v| 3.0 * v).collect());
            type Formula = fn(f32, f32) -> f32;
            let cases: [(Kernel, Formula); 3] = [
                (Kernel::Add, |a, b| a + b),
                (Kernel::TanhBackward, |y, d| d * (1.0 - y * y)),
                (Kernel::SigmoidBackward, |y, d| d * y * (1.0 - y)),
            ];
            for (kernel, f) in cases {
                let want: Vec<f32> = a.iter().zip(&b).map(|(&a, &b)| f(a, b)).collect();
                for isa in Isa::available() {
                    let mut y = vec![9.0f32; len];
                    zip_chunk_on(isa, kernel, &a, &b, &mut y);
                    assert_eq!(bits(&y), bits(&want), "{} path differs at length {len}", isa.name());
                }
            }
            let want: Vec<f32> = a.iter().zip(&b).map(|(a, b)| a + b).collect();
            for isa in Isa::available() {
                let mut acc = a.clone();
                add_assign_chunk_on(isa, &mut acc, &b);
                assert_eq!(bits(&acc), bits(&want), "{} accumulation differs at length {len}", isa.name());
            }
        }
    }
}
