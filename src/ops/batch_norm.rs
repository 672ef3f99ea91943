//! Batch normalisation, training and eval mode, forward and backward.

use super::{expect_shape, views, Views};
use crate::cpu;
use crate::error::Result;
use crate::gpu;
use crate::shape::{BatchNorm2d, BnGeom, Mode};
use crate::tensor::{common_backend, Storage, Tensor};

/// What batch-norm backward needs from its forward: per channel (mean, invstd), `[2·C]`.
#[derive(Debug, Clone)]
pub struct BnSaved(pub Tensor);

/// Batch norm over x: `[N, C, H, W]` with γ, β, running statistics `[C]`.
/// Train: batch statistics, `running_*` updated in place; Eval: running statistics.
pub fn batch_norm2d(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &mut Tensor,
    running_var: &mut Tensor,
    p: &BatchNorm2d,
    mode: Mode,
) -> Result<(Tensor, BnSaved)> {
    const OP: &str = "batch_norm2d";
    let g = BnGeom::new(
        x.shape(),
        &[
            ("weight", gamma.shape()),
            ("bias", beta.shape()),
            ("running_mean", running_mean.shape()),
            ("running_var", running_var.shape()),
        ],
        mode,
    )?;
    common_backend(
        OP,
        &[("x", x), ("weight", gamma), ("bias", beta), ("running_mean", running_mean), ("running_var", running_var)],
    )?;
    let shape = x.shape().to_vec();
    match (x.storage(), gamma.storage(), beta.storage()) {
        (Storage::Cpu(xv), Storage::Cpu(gv), Storage::Cpu(bv)) => {
            let (Storage::Cpu(rm), Storage::Cpu(rv)) = (running_mean.storage_mut(), running_var.storage_mut()) else {
                unreachable!("checked by common_backend")
            };
            let saved = cpu::batch_norm::stats(&g, xv, rm, rv, p, mode);
            let y = cpu::batch_norm::apply(&g, xv, &saved, gv, bv);
            Ok((Tensor::from_cpu(shape, y), BnSaved(Tensor::from_cpu(vec![2 * g.c], saved))))
        }
        (Storage::Gpu(xb), Storage::Gpu(gb), Storage::Gpu(bb)) => {
            let ctx = gpu::context()?;
            let (rm, rv) = (running_mean.gpu_buffer().expect("gpu"), running_var.gpu_buffer().expect("gpu"));
            let saved = gpu::batch_norm::stats(ctx, &g, xb, rm, rv, p, mode);
            let y = gpu::batch_norm::apply(ctx, &g, xb, &saved, gb, bb);
            Ok((Tensor::from_gpu(shape, y), BnSaved(Tensor::from_gpu(vec![2 * g.c], saved))))
        }
        _ => unreachable!("checked by common_backend"),
    }
}

/// Gradients of batch norm.
#[derive(Debug)]
pub struct BnGrads {
    /// `[N, C, H, W]`.
    pub x: Tensor,
    /// dγ, `[C]`.
    pub weight: Tensor,
    /// dβ, `[C]`.
    pub bias: Tensor,
}

/// Gradients of [`batch_norm2d`] for upstream `dy` (same shape as x), with the forward's
/// `saved` statistics and the same `mode`.
pub fn batch_norm2d_backward(x: &Tensor, dy: &Tensor, gamma: &Tensor, saved: &BnSaved, mode: Mode) -> Result<BnGrads> {
    const OP: &str = "batch_norm2d backward";
    let g = BnGeom::new(x.shape(), &[("weight", gamma.shape())], mode)?;
    expect_shape(OP, "grad_y", dy, x.shape())?;
    expect_shape(OP, "saved statistics", &saved.0, &[2 * g.c])?;
    let shape = x.shape().to_vec();
    Ok(match views(OP, &[("x", x), ("grad_y", dy), ("weight", gamma), ("saved", &saved.0)])? {
        Views::Cpu(v) => {
            let (dx, dg, db) = cpu::batch_norm::backward(&g, v[0], v[1], v[3], v[2], mode);
            BnGrads {
                x: Tensor::from_cpu(shape, dx),
                weight: Tensor::from_cpu(vec![g.c], dg),
                bias: Tensor::from_cpu(vec![g.c], db),
            }
        }
        Views::Gpu(v) => {
            let (dx, dg, db) = gpu::batch_norm::backward(gpu::context()?, &g, v[0], v[1], v[3], v[2], mode);
            BnGrads {
                x: Tensor::from_gpu(shape, dx),
                weight: Tensor::from_gpu(vec![g.c], dg),
                bias: Tensor::from_gpu(vec![g.c], db),
            }
        }
    })
}
