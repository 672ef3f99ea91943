//! Differentiable augmentation on the CPU (DiffAugment, Zhao et al. NeurIPS 2020)
//! over `x: [N, C, H, W]`: per-sample translation with zero fill, cutout,
//! brightness + contrast and saturation.
//!
//! The per-sample parameters are the caller's (`train::augment` draws them from a
//! seeded rng), so every op here is a deterministic function of its inputs. Every
//! op is linear in x (brightness adds a constant), so each backward is the adjoint
//! of the linear part: translation by the opposite shift, the same cutout mask,
//! and — the per-sample and per-pixel mean projections being symmetric — the same
//! colour op without the brightness offset.

use rayon::prelude::*;

/// `[N, C, H, W]`.
pub type Dims = [usize; 4];

/// A cutout box `(y0, x0, hh, ww)` clipped to an `h × w` frame: rows `y0..y1`,
/// columns `x0..x1` as `[y0, y1, x0, x1]` (empty when it misses the frame).
pub fn clip_box(b: (i32, i32, usize, usize), h: usize, w: usize) -> [usize; 4] {
    let clip = |start: i32, len: usize, size: usize| {
        let lo = (start as i64).clamp(0, size as i64);
        let hi = (start as i64 + len as i64).clamp(lo, size as i64);
        (lo as usize, hi as usize)
    };
    let (y0, y1) = clip(b.0, b.2, h);
    let (x0, x1) = clip(b.1, b.3, w);
    [y0, y1, x0, x1]
}

/// `y[n,c,i,j] = x[n,c,i−dy,j−dx]`, 0 where that is outside the frame; one `(dy, dx)` per sample.
pub fn translate(x: &[f32], d: Dims, shifts: &[(i32, i32)]) -> Vec<f32> {
    let [_, c, h, w] = d;
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(h * w).zip(x.par_chunks(h * w)).enumerate().for_each(|(p, (yp, xp))| {
        let (dy, dx) = (shifts[p / c].0 as i64, shifts[p / c].1 as i64);
        // destination columns j with 0 ≤ j − dx < w
        let (j0, j1) = (dx.clamp(0, w as i64) as usize, (w as i64 + dx).clamp(0, w as i64) as usize);
        for i in 0..h {
            let src = i as i64 - dy;
            if src < 0 || src >= h as i64 || j0 >= j1 {
                continue;
            }
            let s = src as usize * w;
            let from = (j0 as i64 - dx) as usize;
            yp[i * w + j0..i * w + j1].copy_from_slice(&xp[s + from..s + from + (j1 - j0)]);
        }
    });
    y
}

/// The adjoint of [`translate`]: `gx[n,c,i,j] = g[n,c,i+dy,j+dx]`, 0 outside.
pub fn translate_backward(g: &[f32], d: Dims, shifts: &[(i32, i32)]) -> Vec<f32> {
    let neg: Vec<(i32, i32)> = shifts.iter().map(|&(dy, dx)| (dy.saturating_neg(), dx.saturating_neg())).collect();
    translate(g, d, &neg)
}

/// `y = x·mask`, the mask 0 inside each sample's clipped box `[y0, y1, x0, x1]`
/// (from [`clip_box`]) and 1 elsewhere; its own adjoint.
pub fn cutout(x: &[f32], d: Dims, boxes: &[[usize; 4]]) -> Vec<f32> {
    let [_, c, h, w] = d;
    let mut y = x.to_vec();
    y.par_chunks_mut(h * w).enumerate().for_each(|(p, yp)| {
        let [y0, y1, x0, x1] = boxes[p / c];
        for i in y0..y1 {
            yp[i * w + x0..i * w + x1].fill(0.0);
        }
    });
    y
}

/// Per-sample means over (C, H, W), summed in f64 in index order.
pub fn sample_means(x: &[f32], d: Dims) -> Vec<f64> {
    let chw = d[1] * d[2] * d[3];
    x.par_chunks(chw).map(|s| s.iter().map(|&v| v as f64).sum::<f64>() / chw as f64).collect()
}

/// `y = c_n·(x − m_n) + m_n + b_n` with `m_n` the mean of sample n over (C, H, W):
/// brightness `b` then contrast `c`, as DiffAugment (contrast about the brightened
/// mean, `m_n + b_n`, is the same thing).
pub fn brightness_contrast(x: &[f32], d: Dims, b: &[f32], c: &[f32]) -> Vec<f32> {
    about_mean(x, d, Some(b), c)
}

/// Gradient of [`brightness_contrast`]: `gx = c_n·g + (1 − c_n)·mean_n(g)`.
pub fn brightness_contrast_backward(g: &[f32], d: Dims, c: &[f32]) -> Vec<f32> {
    about_mean(g, d, None, c)
}

fn about_mean(x: &[f32], d: Dims, b: Option<&[f32]>, c: &[f32]) -> Vec<f32> {
    let chw = d[1] * d[2] * d[3];
    let means = sample_means(x, d);
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(chw).zip(x.par_chunks(chw)).enumerate().for_each(|(n, (ys, xs))| {
        let (m, k, off) = (means[n] as f32, c[n], b.map_or(0.0, |b| b[n]));
        ys.iter_mut().zip(xs).for_each(|(y, &x)| *y = k * (x - m) + m + off);
    });
    y
}

/// `y = s_n·(x − μ) + μ` with μ the mean over channels of each pixel (DiffAugment's
/// saturation; the identity for one channel). It is its own adjoint.
pub fn saturation(x: &[f32], d: Dims, s: &[f32]) -> Vec<f32> {
    let [_, c, h, w] = d;
    let hw = h * w;
    let mut y = vec![0.0f32; x.len()];
    y.par_chunks_mut(c * hw).zip(x.par_chunks(c * hw)).enumerate().for_each(|(n, (ys, xs))| {
        for p in 0..hw {
            let mu = ((0..c).map(|ch| xs[ch * hw + p] as f64).sum::<f64>() / c as f64) as f32;
            for ch in 0..c {
                ys[ch * hw + p] = s[n] * (xs[ch * hw + p] - mu) + mu;
            }
        }
    });
    y
}
