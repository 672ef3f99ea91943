//! Differentiable augmentation (DiffAugment, Zhao et al. NeurIPS 2020) on
//! `x: [N, C, H, W]`, forward and backward: translation with zero fill, cutout,
//! brightness + contrast, saturation.
//!
//! Every op takes explicit per-sample parameters (one entry per sample, in batch
//! order); nothing is drawn here (`train::augment` draws them from a seeded rng).

use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu;
use crate::tensor::{Storage, Tensor};

/// The dims of a non-empty `[N, C, H, W]` tensor.
pub(crate) fn dims4(op: &'static str, x: &Tensor) -> Result<[usize; 4]> {
    match *x.shape() {
        [n, c, h, w] if n * c * h * w > 0 => Ok([n, c, h, w]),
        _ => shape_err(op, format!("x must be a non-empty [N, C, H, W] tensor, got shape {:?}", x.shape())),
    }
}

/// Checks that `x` is `[N, C, H, W]` with one parameter per sample in `len`.
fn per_sample(op: &'static str, x: &Tensor, what: &str, len: usize) -> Result<[usize; 4]> {
    let d = dims4(op, x)?;
    if len != d[0] {
        return shape_err(
            op,
            format!("{what} has {len} entries but x {:?} has {} samples; pass one per sample", x.shape(), d[0]),
        );
    }
    Ok(d)
}

fn map(
    x: &Tensor,
    cpu_f: impl FnOnce(&[f32]) -> Vec<f32>,
    gpu_f: impl FnOnce(&gpu::GpuBuffer) -> Result<gpu::GpuBuffer>,
) -> Result<Tensor> {
    let shape = x.shape().to_vec();
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu_f(v)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu_f(b)?),
    })
}

/// Translation per sample with zero fill: `y[n,c,i,j] = x[n,c,i−dy_n,j−dx_n]`, 0 where
/// that lies outside the frame; `shifts`: one `(dy, dx)` per sample (any size: a shift
/// of a whole frame or more gives zeros).
pub fn translate(x: &Tensor, shifts: &[(i32, i32)]) -> Result<Tensor> {
    let d = per_sample("translate", x, "shifts", shifts.len())?;
    map(
        x,
        |v| cpu::augment::translate(v, d, shifts),
        |b| Ok(gpu::augment::translate(gpu::context()?, b, d, shifts, false)),
    )
}

/// Gradient of [`translate`] (its adjoint): `gx[n,c,i,j] = g[n,c,i+dy_n,j+dx_n]`, 0 outside.
pub fn translate_backward(g: &Tensor, shifts: &[(i32, i32)]) -> Result<Tensor> {
    let d = per_sample("translate backward", g, "shifts", shifts.len())?;
    map(
        g,
        |v| cpu::augment::translate_backward(v, d, shifts),
        |b| Ok(gpu::augment::translate(gpu::context()?, b, d, shifts, true)),
    )
}

/// Cutout per sample: `y = x·mask`, the mask 0 inside the box `(y0, x0, hh, ww)` (rows
/// `y0..y0+hh`, columns `x0..x0+ww`, clipped to the frame; y0, x0 may be negative) and
/// 1 elsewhere; one box per sample.
pub fn cutout(x: &Tensor, boxes: &[(i32, i32, usize, usize)]) -> Result<Tensor> {
    let d = per_sample("cutout", x, "boxes", boxes.len())?;
    let clipped: Vec<[usize; 4]> = boxes.iter().map(|&b| cpu::augment::clip_box(b, d[2], d[3])).collect();
    map(x, |v| cpu::augment::cutout(v, d, &clipped), |b| Ok(gpu::augment::cutout(gpu::context()?, b, d, &clipped)))
}

/// Gradient of [`cutout`]: `g·mask` (the op is its own adjoint).
pub fn cutout_backward(g: &Tensor, boxes: &[(i32, i32, usize, usize)]) -> Result<Tensor> {
    cutout(g, boxes)
}

/// Brightness then contrast per sample: `y = c_n·(x − m_n) + m_n + b_n`, `m_n` the mean
/// of sample n over (C, H, W). DiffAugment draws `b ~ U(−0.5, 0.5)` (on [−1, 1] images)
/// and `c ~ U(0.5, 1.5)`. The means are deterministic reductions on both backends.
pub fn brightness_contrast(x: &Tensor, b: &[f32], c: &[f32]) -> Result<Tensor> {
    const OP: &str = "brightness_contrast";
    per_sample(OP, x, "brightness", b.len())?;
    let d = per_sample(OP, x, "contrast", c.len())?;
    map(
        x,
        |v| cpu::augment::brightness_contrast(v, d, b, c),
        |buf| Ok(gpu::augment::brightness_contrast(gpu::context()?, buf, d, Some(b), c)),
    )
}

/// Gradient of [`brightness_contrast`] for upstream `g`: `gx = c_n·g + (1 − c_n)·mean_n(g)`.
pub fn brightness_contrast_backward(g: &Tensor, c: &[f32]) -> Result<Tensor> {
    let d = per_sample("brightness_contrast backward", g, "contrast", c.len())?;
    map(
        g,
        |v| cpu::augment::brightness_contrast_backward(v, d, c),
        |buf| Ok(gpu::augment::brightness_contrast(gpu::context()?, buf, d, None, c)),
    )
}

/// Saturation per sample: `y = s_n·(x − μ) + μ`, μ the mean over channels of each pixel
/// (DiffAugment: `s ~ U(0, 2)`; the identity when C = 1).
pub fn saturation(x: &Tensor, s: &[f32]) -> Result<Tensor> {
    let d = per_sample("saturation", x, "saturation factors", s.len())?;
    map(x, |v| cpu::augment::saturation(v, d, s), |b| Ok(gpu::augment::saturation(gpu::context()?, b, d, s)))
}

/// Gradient of [`saturation`]: `gx = s_n·g + (1 − s_n)·mean over channels of g` (the op
/// is its own adjoint).
pub fn saturation_backward(g: &Tensor, s: &[f32]) -> Result<Tensor> {
    saturation(g, s)
}
