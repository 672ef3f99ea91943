//! Fully connected layer on the CPU: `y = x·Wᵀ + b` through sgemm.

use super::gemm::{sgemm, Mat};

/// x: `[n, i]`, weight: `[o, i]`, bias: `[o]` → y: `[n, o]`.
pub fn forward(x: &[f32], weight: &[f32], bias: Option<&[f32]>, n: usize, i: usize, o: usize) -> Vec<f32> {
    // the bias rows or the GEMM write it in full
    let mut y = super::pool::take(n * o);
    if let Some(b) = bias {
        y.chunks_mut(o).for_each(|r| r.copy_from_slice(b));
    }
    sgemm((n, o, i), Mat::n(x), Mat::t(weight), &mut y, bias.is_some(), rayon::current_num_threads());
    y
}

/// Input gradient: dy: `[n, o]`, weight: `[o, i]` → dx: `[n, i]`.
pub fn grad_input(dy: &[f32], weight: &[f32], n: usize, i: usize, o: usize) -> Vec<f32> {
    let mut dx = super::pool::take(n * i);
    sgemm((n, i, o), Mat::n(dy), Mat::n(weight), &mut dx, false, rayon::current_num_threads());
    dx
}

/// Weight gradient: dy: `[n, o]`, x: `[n, i]` → dW: `[o, i]`.
pub fn grad_weight(dy: &[f32], x: &[f32], n: usize, i: usize, o: usize) -> Vec<f32> {
    let mut dw = super::pool::take(o * i);
    sgemm((o, i, n), Mat::t(dy), Mat::n(x), &mut dw, false, rayon::current_num_threads());
    dw
}
