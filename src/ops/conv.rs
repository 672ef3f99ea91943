//! conv2d and conv_transpose2d, forward and backward, from the three conv primitives.

use super::{expect_shape, views, with_opt, Views};
use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu;
use crate::profile;
use crate::shape::{Conv2d, ConvGeom, ConvTranspose2d};
use crate::tensor::{Storage, Tensor};

fn shape_of(t: Option<&Tensor>) -> Option<&[usize]> {
    t.map(|t| t.shape())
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
    let name = match (op, prim) {
        ("conv2d", _) => "conv2d_forward",
        ("conv_transpose2d", _) => "conv_transpose2d_forward",
        (_, Prim::BackwardFilter) if op.starts_with("conv2d") => "conv2d_grad_weight",
        (_, Prim::BackwardFilter) => "conv_transpose2d_grad_weight",
        _ if op.starts_with("conv2d") => "conv2d_grad_input",
        _ => "conv_transpose2d_grad_input",
    };
    let _p = profile::scope_flops(name, a.backend(), 2.0 * g.macs() as f64);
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
    let _p = profile::scope("bias_grad", x.backend());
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
