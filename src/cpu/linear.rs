//! Fully connected layer on the CPU: `y = x·Wᵀ + b` through sgemm.

use super::gemm::{sgemm, Mat};
use rayon::prelude::*;

/// x: `[n, i]`, weight: `[o, i]`, bias: `[o]` → y: `[n, o]`.
pub fn forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, n: usize, i: usize, o: usize) -> Vec<f32> {
    let mut y = vec![0.0f32; n * o];
    if let Some(b) = bias {
        y.chunks_mut(o).for_each(|r| r.copy_from_slice(b));
    }
    sgemm((n, o, i), Mat::n(x), Mat::t(weight), &mut y, bias.is_some(), rayon::current_num_threads());
    y
}

/// Input gradient: dy: `[n, o]`, weight: `[o, i]` → dx: `[n, i]`.
pub fn grad_input(dy: &[f32], weight: &[f32], n: usize, i: usize, o: usize) -> Vec<f32> {
    let mut dx = vec![0.0f32; n * i];
    sgemm((n, i, o), Mat::n(dy), Mat::n(weight), &mut dx, false, rayon::current_num_threads());
    dx
}

/// Batches up to this size take [`grad_weight`]'s row-by-row path.
const SMALL_BATCH: usize = 32;

/// Weight gradient: dy: `[n, o]`, x: `[n, i]` → dW: `[o, i]`.
///
/// For a small batch this is a product with k = n: gemm 0.19 ran fc1's (k = 16, 512 × 8192)
/// 6–9× slower than gemm 0.18, so each row of dW is built here as n vector updates
/// `dW[r] += dy[b, r]·x[b]`, b in order (x stays in cache, rows run in parallel).
pub fn grad_weight(dy: &[f32], x: &[f32], n: usize, i: usize, o: usize) -> Vec<f32> {
    let mut dw = vec![0.0f32; o * i];
    if n <= SMALL_BATCH {
        dw.par_chunks_mut(i.max(1)).enumerate().for_each(|(r, row)| {
            for b in 0..n {
                let g = dy[b * o + r];
                row.iter_mut().zip(&x[b * i..][..i]).for_each(|(w, &v)| *w += g * v);
            }
        });
        return dw;
    }
    sgemm((o, i, n), Mat::t(dy), Mat::n(x), &mut dw, false, rayon::current_num_threads());
    dw
}
