//! The dispatch layer: one function per op, run on the backend the tensors live on.
//!
//! Shapes are checked here once (through `shape.rs`), before either backend runs.

use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu::{self, GpuBuffer};
use crate::shape::{BatchNorm2d, BnGeom, Conv2d, ConvGeom, ConvTranspose2d, Mode};
use crate::tensor::{common_backend, Backend, Storage, Tensor};

/// Borrowed storage of several tensors known to share one backend.
enum Views<'a> {
    Cpu(Vec<&'a [f32]>),
    Gpu(Vec<&'a GpuBuffer>),
}

fn views<'a>(op: &'static str, ts: &[(&str, &'a Tensor)]) -> Result<Views<'a>> {
    Ok(match common_backend(op, ts)? {
        Backend::Cpu => Views::Cpu(ts.iter().map(|t| t.1.cpu_data().expect("cpu")).collect()),
        Backend::Gpu => Views::Gpu(ts.iter().map(|t| t.1.gpu_buffer().expect("gpu")).collect()),
    })
}

fn shape_of(t: Option<&Tensor>) -> Option<&[usize]> {
    t.map(|t| t.shape())
}

fn with_opt<'a>(
    mut v: Vec<(&'static str, &'a Tensor)>,
    name: &'static str,
    t: Option<&'a Tensor>,
) -> Vec<(&'static str, &'a Tensor)> {
    if let Some(t) = t {
        v.push((name, t));
    }
    v
}

fn expect_shape(op: &'static str, name: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.shape() != want {
        return shape_err(op, format!("{name} must have shape {want:?}, got {:?}", t.shape()));
    }
    Ok(())
}

/// The conv primitives on either backend; `a`/`b` are the two inputs of the primitive.
#[derive(Clone, Copy)]
enum Prim {
    Forward,
    BackwardData,
    BackwardFilter,
}

fn conv_prim(
    op: &'static str,
    g: &ConvGeom,
    prim: Prim,
    a: &Tensor,
    b: &Tensor,
    bias: Option<&Tensor>,
) -> Result<Tensor> {
    let out_shape = match prim {
        Prim::Forward => g.out_shape(),
        Prim::BackwardData => g.image_shape(),
        Prim::BackwardFilter => g.weight_shape(),
    };
    Ok(match views(op, &with_opt(vec![("a", a), ("b", b)], "bias", bias))? {
        Views::Cpu(v) => {
            let bias = v.get(2).copied();
            let data = match prim {
                Prim::Forward => cpu::conv::forward(g, v[0], v[1], bias),
                Prim::BackwardData => cpu::conv::backward_data(g, v[0], v[1], bias),
                Prim::BackwardFilter => cpu::conv::backward_filter(g, v[0], v[1]),
            };
            Tensor::from_cpu(out_shape, data)
        }
        Views::Gpu(v) => {
            let ctx = gpu::context()?;
            let bias = v.get(2).copied();
            let buf = match prim {
                Prim::Forward => gpu::conv::forward(ctx, g, v[0], v[1], bias),
                Prim::BackwardData => gpu::conv::backward_data(ctx, g, v[0], v[1], bias),
                Prim::BackwardFilter => gpu::conv::backward_filter(ctx, g, v[0], v[1]),
            };
            Tensor::from_gpu(out_shape, buf)
        }
    })
}

/// Per-channel sums of `x: [n, c, …]` → `[c]`.
pub fn channel_sum(x: &Tensor) -> Result<Tensor> {
    let s = x.shape();
    if s.len() < 2 {
        return shape_err("channel_sum", format!("input must have at least 2 dimensions, got {s:?}"));
    }
    let (n, c, plane) = (s[0], s[1], s[2..].iter().product());
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(vec![c], cpu::conv::channel_sum(v, n, c, plane)),
        Storage::Gpu(b) => Tensor::from_gpu(vec![c], gpu::reduce::channel_sum(gpu::context()?, b, n, c, plane)),
    })
}

/// Gradients of a conv-like op.
#[derive(Debug)]
pub struct ConvGrads {
    /// Same shape as the op's input x.
    pub x: Tensor,
    /// Same shape as the weight.
    pub weight: Tensor,
    /// `[C_out]`, when the op had a bias.
    pub bias: Option<Tensor>,
}

/// `y = conv2d(x, weight) + bias`; x: `[N, C_in, H, W]`, weight: `[C_out, C_in, kh, kw]`,
/// bias: `[C_out]` → y: `[N, C_out, Ho, Wo]`, Ho = ⌊(H + 2p − kh)/s⌋ + 1.
pub fn conv2d(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, p: &Conv2d) -> Result<Tensor> {
    let g = ConvGeom::conv2d(x.shape(), weight.shape(), shape_of(bias), p)?;
    conv_prim("conv2d", &g, Prim::Forward, x, weight, bias)
}

/// Input gradient of [`conv2d`]: `dy: [N, C_out, Ho, Wo]` → `[N, C_in, H, W]` (= `x_shape`).
pub fn conv2d_grad_input(x_shape: &[usize], weight: &Tensor, dy: &Tensor, p: &Conv2d) -> Result<Tensor> {
    const OP: &str = "conv2d backward";
    let g = ConvGeom::conv2d(x_shape, weight.shape(), None, p)?;
    expect_shape(OP, "grad_y", dy, &g.out_shape())?;
    conv_prim(OP, &g, Prim::BackwardData, dy, weight, None)
}

/// Weight gradient of [`conv2d`]: x and `dy: [N, C_out, Ho, Wo]` → `[C_out, C_in, kh, kw]` (= `weight_shape`).
pub fn conv2d_grad_weight(x: &Tensor, dy: &Tensor, weight_shape: &[usize], p: &Conv2d) -> Result<Tensor> {
    const OP: &str = "conv2d backward";
    let g = ConvGeom::conv2d(x.shape(), weight_shape, None, p)?;
    expect_shape(OP, "grad_y", dy, &g.out_shape())?;
    conv_prim(OP, &g, Prim::BackwardFilter, x, dy, None)
}

/// Gradients of [`conv2d`] for upstream `dy: [N, C_out, Ho, Wo]`; the bias gradient
/// is computed when `with_bias`.
pub fn conv2d_backward(x: &Tensor, weight: &Tensor, dy: &Tensor, with_bias: bool, p: &Conv2d) -> Result<ConvGrads> {
    Ok(ConvGrads {
        x: conv2d_grad_input(x.shape(), weight, dy, p)?,
        weight: conv2d_grad_weight(x, dy, weight.shape(), p)?,
        bias: if with_bias { Some(channel_sum(dy)?) } else { None },
    })
}

/// `y = conv_transpose2d(x, weight) + bias`; x: `[N, C_in, H, W]`, weight:
/// `[C_in, C_out, kh, kw]`, bias: `[C_out]` → y: `[N, C_out, (H−1)·s − 2p + kh + op, …]`.
pub fn conv_transpose2d(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>, p: &ConvTranspose2d) -> Result<Tensor> {
    let g = ConvGeom::conv_transpose2d(x.shape(), weight.shape(), shape_of(bias), p)?;
    conv_prim("conv_transpose2d", &g, Prim::BackwardData, x, weight, bias)
}

/// Input gradient of [`conv_transpose2d`]: `dy` of the output's shape → `x_shape`.
pub fn conv_transpose2d_grad_input(
    x_shape: &[usize],
    weight: &Tensor,
    dy: &Tensor,
    p: &ConvTranspose2d,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose2d backward";
    let g = ConvGeom::conv_transpose2d(x_shape, weight.shape(), None, p)?;
    expect_shape(OP, "grad_y", dy, &g.image_shape())?;
    conv_prim(OP, &g, Prim::Forward, dy, weight, None)
}

/// Weight gradient of [`conv_transpose2d`]: x and `dy` → `[C_in, C_out, kh, kw]` (= `weight_shape`).
pub fn conv_transpose2d_grad_weight(
    x: &Tensor,
    dy: &Tensor,
    weight_shape: &[usize],
    p: &ConvTranspose2d,
) -> Result<Tensor> {
    const OP: &str = "conv_transpose2d backward";
    let g = ConvGeom::conv_transpose2d(x.shape(), weight_shape, None, p)?;
    expect_shape(OP, "grad_y", dy, &g.image_shape())?;
    conv_prim(OP, &g, Prim::BackwardFilter, dy, x, None)
}

/// Gradients of [`conv_transpose2d`] for upstream `dy` of the output's shape.
pub fn conv_transpose2d_backward(
    x: &Tensor,
    weight: &Tensor,
    dy: &Tensor,
    with_bias: bool,
    p: &ConvTranspose2d,
) -> Result<ConvGrads> {
    Ok(ConvGrads {
        x: conv_transpose2d_grad_input(x.shape(), weight, dy, p)?,
        weight: conv_transpose2d_grad_weight(x, dy, weight.shape(), p)?,
        bias: if with_bias { Some(channel_sum(dy)?) } else { None },
    })
}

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

/// Leaky ReLU over any shape: `x > 0 ? x : slope·x` (ReLU: slope 0).
pub fn leaky_relu(x: &Tensor, slope: f32) -> Result<Tensor> {
    let shape = x.shape().to_vec();
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu::leaky_relu::forward(v, slope)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::leaky_relu::forward(gpu::context()?, b, slope)),
    })
}

/// Gradient of [`leaky_relu`]: `x > 0 ? dy : slope·dy`.
pub fn leaky_relu_backward(x: &Tensor, dy: &Tensor, slope: f32) -> Result<Tensor> {
    const OP: &str = "leaky_relu backward";
    expect_shape(OP, "grad_y", dy, x.shape())?;
    let shape = x.shape().to_vec();
    Ok(match views(OP, &[("x", x), ("grad_y", dy)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::leaky_relu::backward(v[0], v[1], slope)),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::leaky_relu::backward(gpu::context()?, v[0], v[1], slope)),
    })
}
