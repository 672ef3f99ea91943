//! Convolution on the CPU: im2col + sgemm, parallel over images with rayon.
//!
//! The three primitives of [`ConvGeom`] serve conv2d and conv_transpose2d in
//! both directions (see `shape.rs`). Weight gradients are summed over fixed
//! chunks of images in a fixed order, so results do not depend on thread count.

use super::gemm::{sgemm, Mat};
use crate::shape::ConvGeom;
use rayon::prelude::*;

/// Images per weight-gradient partial sum; fixed so results are deterministic.
const FILTER_CHUNK: usize = 4;

/// Unrolls one image `[c_in, h, w]` into `col: [c_in·kh·kw, ho·wo]` (zeros at padding).
fn im2col(g: &ConvGeom, img: &[f32], col: &mut [f32]) {
    let p = g.ho * g.wo;
    for ci in 0..g.c_in {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = &mut col[((ci * g.kh + ky) * g.kw + kx) * p..][..p];
                for oy in 0..g.ho {
                    let iy = (oy * g.stride + ky) as isize - g.padding as isize;
                    let dst = &mut row[oy * g.wo..][..g.wo];
                    if iy < 0 || iy >= g.h as isize {
                        dst.fill(0.0);
                        continue;
                    }
                    let src = &img[(ci * g.h + iy as usize) * g.w..][..g.w];
                    for (ox, d) in dst.iter_mut().enumerate() {
                        let ix = (ox * g.stride + kx) as isize - g.padding as isize;
                        *d = if ix >= 0 && ix < g.w as isize { src[ix as usize] } else { 0.0 };
                    }
                }
            }
        }
    }
}

/// Adds `col: [c_in·kh·kw, ho·wo]` back into one image `[c_in, h, w]` (the adjoint of im2col).
fn col2im(g: &ConvGeom, col: &[f32], img: &mut [f32]) {
    let p = g.ho * g.wo;
    for ci in 0..g.c_in {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = &col[((ci * g.kh + ky) * g.kw + kx) * p..][..p];
                for oy in 0..g.ho {
                    let iy = (oy * g.stride + ky) as isize - g.padding as isize;
                    if iy < 0 || iy >= g.h as isize {
                        continue;
                    }
                    let dst = &mut img[(ci * g.h + iy as usize) * g.w..][..g.w];
                    for (ox, v) in row[oy * g.wo..][..g.wo].iter().enumerate() {
                        let ix = (ox * g.stride + kx) as isize - g.padding as isize;
                        if ix >= 0 && ix < g.w as isize {
                            dst[ix as usize] += v;
                        }
                    }
                }
            }
        }
    }
}

/// Runs `f(image_index, out_chunk)` over images; parallel across images when there
/// are enough of them, otherwise one image at a time with a multi-threaded gemm.
fn per_image(n: usize, out: &mut [f32], f: impl Fn(usize, &mut [f32], usize) + Sync) {
    let per = out.len() / n;
    let threads = rayon::current_num_threads();
    if n >= threads {
        out.par_chunks_mut(per).enumerate().for_each(|(i, o)| f(i, o, 1));
    } else {
        out.chunks_mut(per).enumerate().for_each(|(i, o)| f(i, o, threads));
    }
}

/// Adds `bias[c]` to every `[.., c, plane]` of `x: [n, c, plane]`.
fn add_bias(x: &mut [f32], bias: &[f32], plane: usize) {
    let c = bias.len();
    x.par_chunks_mut(plane).enumerate().for_each(|(i, p)| {
        let b = bias[i % c];
        p.iter_mut().for_each(|v| *v += b);
    });
}

/// Convolution forward: image `[n, c_in, h, w]`, weight `[c_out, c_in, kh, kw]`,
/// bias `[c_out]` → out `[n, c_out, ho, wo]`.
pub fn forward(g: &ConvGeom, image: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (k, p) = (g.k(), g.ho * g.wo);
    let mut out = vec![0.0f32; g.n * g.c_out * p];
    per_image(g.n, &mut out, |i, o, threads| {
        let mut col = vec![0.0f32; k * p];
        im2col(g, &image[i * g.c_in * g.h * g.w..][..g.c_in * g.h * g.w], &mut col);
        sgemm((g.c_out, p, k), Mat::n(weight), Mat::n(&col), o, false, threads);
    });
    if let Some(b) = bias {
        add_bias(&mut out, b, p);
    }
    out
}

/// Convolution backward-data (= transposed-convolution forward): out-side tensor
/// `[n, c_out, ho, wo]`, weight `[c_out, c_in, kh, kw]`, optional image-side bias
/// `[c_in]` → image-side tensor `[n, c_in, h, w]`.
pub fn backward_data(g: &ConvGeom, out: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (k, p, plane) = (g.k(), g.ho * g.wo, g.h * g.w);
    let mut image = vec![0.0f32; g.n * g.c_in * plane];
    per_image(g.n, &mut image, |i, img, threads| {
        let mut col = vec![0.0f32; k * p];
        sgemm(
            (k, p, g.c_out),
            Mat::t(weight),
            Mat::n(&out[i * g.c_out * p..][..g.c_out * p]),
            &mut col,
            false,
            threads,
        );
        col2im(g, &col, img);
    });
    if let Some(b) = bias {
        add_bias(&mut image, b, plane);
    }
    image
}

/// Convolution backward-filter: image `[n, c_in, h, w]`, out-side gradient
/// `[n, c_out, ho, wo]` → weight gradient `[c_out, c_in, kh, kw]`.
pub fn backward_filter(g: &ConvGeom, image: &[f32], out: &[f32]) -> Vec<f32> {
    let (k, p) = (g.k(), g.ho * g.wo);
    let (img_len, out_len) = (g.c_in * g.h * g.w, g.c_out * p);
    let chunks: Vec<usize> = (0..g.n).step_by(FILTER_CHUNK).collect();
    let threads = if chunks.len() >= rayon::current_num_threads() { 1 } else { rayon::current_num_threads() };
    let partials: Vec<Vec<f32>> = chunks
        .par_iter()
        .map(|&start| {
            let mut dw = vec![0.0f32; g.c_out * k];
            let mut col = vec![0.0f32; k * p];
            for i in start..(start + FILTER_CHUNK).min(g.n) {
                im2col(g, &image[i * img_len..][..img_len], &mut col);
                sgemm((g.c_out, k, p), Mat::n(&out[i * out_len..][..out_len]), Mat::t(&col), &mut dw, true, threads);
            }
            dw
        })
        .collect();
    let mut iter = partials.into_iter();
    let mut total = iter.next().unwrap_or_else(|| vec![0.0; g.c_out * k]);
    for part in iter {
        total.iter_mut().zip(&part).for_each(|(t, v)| *t += v);
    }
    total
}

/// Per-channel sums of `x: [n, c, plane]` → `[c]` (bias gradients), accumulated in f64.
pub fn channel_sum(x: &[f32], n: usize, c: usize, plane: usize) -> Vec<f32> {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            (0..n).map(|i| x[(i * c + ch) * plane..][..plane].iter().map(|&v| v as f64).sum::<f64>()).sum::<f64>()
                as f32
        })
        .collect()
}
