//! The fully connected layer (PyTorch `Linear`: weight `[out, in]`).

use super::{expect_shape, views, with_opt, Views};
use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu;
use crate::profile;
use crate::tensor::Tensor;

/// (n, in, out) of x `[N, in]` and weight `[out, in]`.
fn dims(op: &'static str, x: &[usize], w: &[usize]) -> Result<(usize, usize, usize)> {
    match (x, w) {
        ([n, i], [o, wi]) if i == wi => Ok((*n, *i, *o)),
        _ => shape_err(op, format!("input x {x:?} must be [N, in] and weight {w:?} [out, in] with the same in")),
    }
}

/// `y = x·Wᵀ + b`; x: `[N, in]`, weight: `[out, in]`, bias: `[out]` → y: `[N, out]`.
pub fn linear(x: &Tensor, weight: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
    const OP: &str = "linear";
    let (n, i, o) = dims(OP, x.shape(), weight.shape())?;
    if let Some(b) = bias {
        expect_shape(OP, "bias", b, &[o])?;
    }
    let _p = profile::scope_flops("linear_forward", x.backend(), 2.0 * (n * i * o) as f64);
    Ok(match views(OP, &with_opt(vec![("x", x), ("weight", weight)], "bias", bias))? {
        Views::Cpu(v) => Tensor::from_cpu(vec![n, o], cpu::linear::forward(v[0], v[1], v.get(2).copied(), n, i, o)),
        Views::Gpu(v) => {
            Tensor::from_gpu(vec![n, o], gpu::linear::forward(gpu::context()?, v[0], v[1], v.get(2).copied(), n, i, o))
        }
    })
}

/// Input gradient of [`linear`]: dy: `[N, out]`, weight: `[out, in]` → `[N, in]`.
pub fn linear_grad_input(dy: &Tensor, weight: &Tensor) -> Result<Tensor> {
    const OP: &str = "linear backward";
    let (o, i) = match weight.shape() {
        [o, i] => (*o, *i),
        s => return shape_err(OP, format!("weight must be [out, in], got {s:?}")),
    };
    let n = dy.shape().first().copied().unwrap_or(0);
    expect_shape(OP, "grad_y", dy, &[n, o])?;
    let _p = profile::scope_flops("linear_grad_input", dy.backend(), 2.0 * (n * i * o) as f64);
    Ok(match views(OP, &[("grad_y", dy), ("weight", weight)])? {
        Views::Cpu(v) => Tensor::from_cpu(vec![n, i], cpu::linear::grad_input(v[0], v[1], n, i, o)),
        Views::Gpu(v) => Tensor::from_gpu(vec![n, i], gpu::linear::grad_input(gpu::context()?, v[0], v[1], n, i, o)),
    })
}

/// Weight gradient of [`linear`]: dy: `[N, out]`, x: `[N, in]` → `[out, in]`.
/// The bias gradient is `ops::channel_sum(dy)`.
pub fn linear_grad_weight(dy: &Tensor, x: &Tensor) -> Result<Tensor> {
    const OP: &str = "linear backward";
    let (n, o, i) = match (dy.shape(), x.shape()) {
        ([n, o], [nx, i]) if n == nx => (*n, *o, *i),
        (d, s) => return shape_err(OP, format!("grad_y {d:?} must be [N, out] and input x {s:?} [N, in]")),
    };
    let _p = profile::scope_flops("linear_grad_weight", dy.backend(), 2.0 * (n * i * o) as f64);
    Ok(match views(OP, &[("grad_y", dy), ("x", x)])? {
        Views::Cpu(v) => Tensor::from_cpu(vec![o, i], cpu::linear::grad_weight(v[0], v[1], n, i, o)),
        Views::Gpu(v) => Tensor::from_gpu(vec![o, i], gpu::linear::grad_weight(gpu::context()?, v[0], v[1], n, i, o)),
    })
}
