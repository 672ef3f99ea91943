//! Batch normalisation, training and eval mode, forward and backward.

use super::{expect_shape, views, Views};
use crate::cpu;
use crate::error::Result;
use crate::gpu;
use crate::profile;
use crate::shape::{BatchNorm2d, BnGeom, Mode};
use crate::tensor::{common_backend, Storage, Tensor};

/// What batch-norm backward needs from its forward: per channel (mean, invstd), `[2·C]`.
#[derive(Debug, Clone)]
pub struct BnSaved(pub Tensor);

/// The geometry of a batch norm over x `[N, C, H, W]` with per-channel `[C]` parameters and
/// running statistics, all on one backend.
fn check_inputs(
    op: &'static str,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &Tensor,
    running_var: &Tensor,
    mode: Mode,
) -> Result<BnGeom> {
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
        op,
        &[("x", x), ("weight", gamma), ("bias", beta), ("running_mean", running_mean), ("running_var", running_var)],
    )?;
    Ok(g)
}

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
    let g = check_inputs("batch_norm2d", x, gamma, beta, running_mean, running_var, mode)?;
    let shape = x.shape().to_vec();
    let _p = profile::scope("batch_norm2d_forward", x.backend());
    match (x.storage(), gamma.storage(), beta.storage()) {
        (Storage::Cpu(_), Storage::Cpu(_), Storage::Cpu(_)) => {
            Ok(cpu_forward(&g, x, gamma, beta, running_mean, running_var, p, mode, None))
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

/// Batch norm followed by leaky ReLU with `slope` ≥ 0 (ReLU: 0): `leaky_relu(batch_norm2d(x))`,
/// the two ops the model runs back to back, as one op. Same arguments and statistics as
/// [`batch_norm2d`]; the CPU backend normalises and activates in one pass, the GPU runs the
/// two kernels. Returns the activation's output and the statistics.
#[allow(clippy::too_many_arguments)]
pub fn batch_norm2d_act(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &mut Tensor,
    running_var: &mut Tensor,
    p: &BatchNorm2d,
    mode: Mode,
    slope: f32,
) -> Result<(Tensor, BnSaved)> {
    check_slope("batch_norm2d_act", slope)?;
    if x.backend() == crate::Backend::Gpu {
        let (y, saved) = batch_norm2d(x, gamma, beta, running_mean, running_var, p, mode)?;
        let _p = profile::scope("batch_norm2d_act_forward", x.backend());
        return Ok((super::leaky_relu(&y, slope)?, saved));
    }
    let g = check_inputs("batch_norm2d_act", x, gamma, beta, running_mean, running_var, mode)?;
    let _p = profile::scope("batch_norm2d_act_forward", x.backend());
    Ok(cpu_forward(&g, x, gamma, beta, running_mean, running_var, p, mode, Some(slope)))
}

/// The CPU forward of [`batch_norm2d`] (`act` None) and [`batch_norm2d_act`] (`act`: the
/// leaky ReLU slope) on inputs [`check_inputs`] accepted as CPU tensors.
#[allow(clippy::too_many_arguments)]
fn cpu_forward(
    g: &BnGeom,
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    running_mean: &mut Tensor,
    running_var: &mut Tensor,
    p: &BatchNorm2d,
    mode: Mode,
    act: Option<f32>,
) -> (Tensor, BnSaved) {
    let (Storage::Cpu(xv), Storage::Cpu(gv), Storage::Cpu(bv)) = (x.storage(), gamma.storage(), beta.storage()) else {
        unreachable!("checked by common_backend")
    };
    let (Storage::Cpu(rm), Storage::Cpu(rv)) = (running_mean.storage_mut(), running_var.storage_mut()) else {
        unreachable!("checked by common_backend")
    };
    let (y, saved) = cpu::batch_norm::forward(g, xv, rm, rv, p, mode, gv, bv, act);
    (Tensor::from_cpu(x.shape().to_vec(), y), BnSaved(Tensor::from_cpu(vec![2 * g.c], saved)))
}

fn check_slope(op: &'static str, slope: f32) -> Result<()> {
    if slope.is_nan() || slope < 0.0 {
        return Err(crate::error::Error::Unsupported {
            op,
            what: format!("slope {slope}"),
            hint: "the fused op takes slopes ≥ 0; run batch_norm2d then leaky_relu",
        });
    }
    Ok(())
}

/// Gradients of [`batch_norm2d_act`] for upstream `dy` (same shape as x), from its input
/// `x`, its output `y`, the statistics and the same `mode` and `slope`.
pub fn batch_norm2d_act_backward(
    x: &Tensor,
    y: &Tensor,
    dy: &Tensor,
    gamma: &Tensor,
    saved: &BnSaved,
    mode: Mode,
    slope: f32,
) -> Result<BnGrads> {
    const OP: &str = "batch_norm2d_act backward";
    check_slope(OP, slope)?;
    expect_shape(OP, "output y", y, x.shape())?;
    if x.backend() == crate::Backend::Gpu {
        // for slope ≥ 0, y > 0 exactly where the activation's input is > 0
        let d = {
            let _p = profile::scope("batch_norm2d_act_backward", x.backend());
            super::leaky_relu_backward(y, dy, slope)?
        };
        return batch_norm2d_backward(x, &d, gamma, saved, mode);
    }
    let g = BnGeom::new(x.shape(), &[("weight", gamma.shape())], mode)?;
    expect_shape(OP, "grad_y", dy, x.shape())?;
    expect_shape(OP, "saved statistics", &saved.0, &[2 * g.c])?;
    let _p = profile::scope("batch_norm2d_act_backward", x.backend());
    let Views::Cpu(v) = views(OP, &[("x", x), ("grad_y", dy), ("weight", gamma), ("saved", &saved.0), ("y", y)])?
    else {
        return Err(crate::error::Error::BackendMismatch { op: OP, detail: "expected CPU tensors".into() });
    };
    let (dx, dg, db) = cpu::batch_norm::backward_act(&g, v[0], v[1], Some((v[4], slope)), v[3], v[2], mode);
    Ok(BnGrads {
        x: Tensor::from_cpu(x.shape().to_vec(), dx),
        weight: Tensor::from_cpu(vec![g.c], dg),
        bias: Tensor::from_cpu(vec![g.c], db),
    })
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
    let _p = profile::scope("batch_norm2d_backward", x.backend());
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
