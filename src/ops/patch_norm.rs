//! Differentiable patch normalisation (SeqSLAM's, with an eps), forward and backward,
//! on `[N, C, H, W]`.

use super::augment::dims4;
use super::{expect_shape, views, Views};
use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu;
use crate::tensor::{Storage, Tensor};

fn check(op: &'static str, x: &Tensor, patch: usize, eps: f32) -> Result<[usize; 4]> {
    let d = dims4(op, x)?;
    if patch == 0 {
        return shape_err(op, "patch must be at least 1 (SeqSLAM uses 8)");
    }
    if !(eps > 0.0 && eps.is_finite()) {
        return shape_err(
            op,
            format!("eps must be finite and > 0 (e.g. 1e-5), got {eps}: a constant cell would divide by zero"),
        );
    }
    Ok(d)
}

/// Patch normalisation: each (n, c) plane is split into `patch × patch` cells from the
/// top-left (the last cells smaller when H or W is not a multiple of `patch`, as
/// `place::seqslam::patch_normalise`), each cell to `(x − μ)/sqrt(σ² + eps)` with its own
/// mean and biased variance. x: `[N, C, H, W]` → the same shape.
pub fn patch_norm(x: &Tensor, patch: usize, eps: f32) -> Result<Tensor> {
    let [_, _, h, w] = check("patch_norm", x, patch, eps)?;
    let shape = x.shape().to_vec();
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu::patch_norm::forward(v, h, w, patch, eps)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::patch_norm::forward(gpu::context()?, b, h, w, patch, eps)),
    })
}

/// Gradient of [`patch_norm`] for upstream `g` (x's shape): per cell, with
/// `x̂ = (x − μ)/sqrt(σ² + eps)`, `gx = (g − mean(g) − x̂·mean(g·x̂))/sqrt(σ² + eps)`.
pub fn patch_norm_backward(x: &Tensor, g: &Tensor, patch: usize, eps: f32) -> Result<Tensor> {
    const OP: &str = "patch_norm backward";
    let [_, _, h, w] = check(OP, x, patch, eps)?;
    expect_shape(OP, "grad_y", g, x.shape())?;
    let shape = x.shape().to_vec();
    Ok(match views(OP, &[("x", x), ("grad_y", g)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::patch_norm::backward(v[0], v[1], h, w, patch, eps)),
        Views::Gpu(v) => {
            Tensor::from_gpu(shape, gpu::patch_norm::backward(gpu::context()?, v[0], v[1], h, w, patch, eps))
        }
    })
}
