//! SeqSLAM's patch normalisation (step 1) of grey frames.

use rayon::prelude::*;

/// Patch normalisation of grey frames `frames: [N, H·W]` (row-major `h × w`).
pub fn patch_normalise(frames: &[f32], h: usize, w: usize, patch: usize) -> Vec<f32> {
    let mut out = frames.to_vec();
    out.par_chunks_mut(h * w).for_each(|img| {
        for y0 in (0..h).step_by(patch) {
            for x0 in (0..w).step_by(patch) {
                let (y1, x1) = ((y0 + patch).min(h), (x0 + patch).min(w));
                let cells = || (y0..y1).flat_map(move |y| (x0..x1).map(move |x| y * w + x));
                let m = ((y1 - y0) * (x1 - x0)) as f64;
                let mean = cells().map(|i| img[i] as f64).sum::<f64>() / m;
                let var = cells().map(|i| (img[i] as f64 - mean).powi(2)).sum::<f64>() / m;
                let sd = var.sqrt();
                for i in cells() {
                    img[i] = if sd > 0.0 { ((img[i] as f64 - mean) / sd) as f32 } else { 0.0 };
                }
            }
        }
    });
    out
}
