//! Leaky ReLU on the CPU: `y = x` for `x > 0`, else `slope·x`; ReLU is slope 0.
//!
//! The chunk loops are `multiversion!` kernels with `slope` passed by value: as closures
//! over a captured `slope`, they compiled to a scalar loop with a branch on the sign, which
//! mispredicts on every other element of a real activation (the backward ran at ~5 GB/s
//! inside a training step). Both sides of the select are computed, so the copies are
//! branch-free vector code and give the same bits as the branchy form.

use super::simd::multiversion;
use rayon::prelude::*;

const CHUNK: usize = 1 << 14;

multiversion! {
    /// `y[i] = x[i] > 0 ? x[i] : slope·x[i]`.
    fn forward_chunk / forward_chunk_on(x: &[f32], y: &mut [f32], slope: f32) {
        for (y, &x) in y.iter_mut().zip(x) {
            let s = slope * x;
            *y = if x > 0.0 { x } else { s };
        }
    }
}

multiversion! {
    /// `dx[i] = x[i] > 0 ? dy[i] : slope·dy[i]`.
    fn backward_chunk / backward_chunk_on(x: &[f32], dy: &[f32], dx: &mut [f32], slope: f32) {
        for ((d, &x), &g) in dx.iter_mut().zip(x).zip(dy) {
            let s = slope * g;
            *d = if x > 0.0 { g } else { s };
        }
    }
}

/// Forward over any shape.
pub fn forward(x: &[f32], slope: f32) -> Vec<f32> {
    let mut y = super::pool::take(x.len());
    y.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(y, x)| forward_chunk(x, y, slope));
    y
}

/// Backward: `dx = dy` where `x > 0`, else `slope·dy` (so the derivative at 0 is `slope`).
pub fn backward(x: &[f32], dy: &[f32], slope: f32) -> Vec<f32> {
    let mut dx = super::pool::take(x.len());
    dx.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK).zip(dy.par_chunks(CHUNK)))
        .for_each(|(d, (x, dy))| backward_chunk(x, dy, d, slope));
    dx
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// Every compiled copy gives the branchy scalar definition's bits, signed zeros, NaN and
    /// infinities included, at lengths below, at and past the vector widths.
    #[test]
    fn every_isa_copy_gives_the_definitions_bits() {
        let special = [0.0f32, -0.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e-40, -1e-40];
        for len in LENGTHS {
            let mut x = values(len, 0);
            let n = special.len().min(len);
            x[..n].copy_from_slice(&special[..n]);
            let dy: Vec<f32> = values(len, 1).iter().map(|v| 3.0 * v).collect();
            for slope in [0.0f32, 0.2, 1.5] {
                let want_y: Vec<f32> = x.iter().map(|&x| if x > 0.0 { x } else { slope * x }).collect();
                let want_dx: Vec<f32> = x.iter().zip(&dy).map(|(&x, &g)| if x > 0.0 { g } else { slope * g }).collect();
                for isa in Isa::available() {
                    let (mut y, mut dx) = (vec![9.0f32; len], vec![9.0f32; len]);
                    forward_chunk_on(isa, &x, &mut y, slope);
                    backward_chunk_on(isa, &x, &dy, &mut dx, slope);
                    assert_eq!(
                        bits(&y),
                        bits(&want_y),
                        "{} forward differs at length {len}, slope {slope}",
                        isa.name()
                    );
                    assert_eq!(
                        bits(&dx),
                        bits(&want_dx),
                        "{} backward differs at length {len}, slope {slope}",
                        isa.name()
                    );
                }
            }
        }
    }
}
