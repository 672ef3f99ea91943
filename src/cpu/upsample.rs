//! Nearest-neighbour 2× upsampling on the CPU: `[N, C, H, W] → [N, C, 2H, 2W]`
//! (the resize half of a resize-convolution, Odena et al. 2016, which avoids the
//! checkerboard of strided transposed convolutions).

use rayon::prelude::*;

/// `y[n,c,i,j] = x[n,c,⌊i/2⌋,⌊j/2⌋]`; x given as planes of `h × w`.
pub fn nearest2x(x: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut y = vec![0.0f32; 4 * x.len()];
    y.par_chunks_mut(4 * h * w).zip(x.par_chunks(h * w)).for_each(|(yp, xp)| {
        for i in 0..2 * h {
            for j in 0..2 * w {
                yp[i * 2 * w + j] = xp[(i / 2) * w + j / 2];
            }
        }
    });
    y
}

/// Gradient of [`nearest2x`]: each input gets the sum of its 2×2 block of `g`
/// (`[N, C, 2h, 2w]`), added in the order top-left, top-right, bottom-left, bottom-right.
pub fn nearest2x_backward(g: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut gx = vec![0.0f32; g.len() / 4];
    let ow = 2 * w;
    gx.par_chunks_mut(h * w).zip(g.par_chunks(4 * h * w)).for_each(|(dp, gp)| {
        for i in 0..h {
            for j in 0..w {
                let k = 2 * i * ow + 2 * j;
                dp[i * w + j] = gp[k] + gp[k + 1] + gp[k + ow] + gp[k + ow + 1];
            }
        }
    });
    gx
}
