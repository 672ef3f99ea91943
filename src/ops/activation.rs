//! Activations: leaky ReLU (ReLU = slope 0), tanh, sigmoid, forward and backward.

use super::{expect_shape, views, Views};
use crate::cpu;
use crate::error::Result;
use crate::gpu;
use crate::profile;
use crate::tensor::{Storage, Tensor};

/// Leaky ReLU over any shape: `x > 0 ? x : slope·x` (ReLU: slope 0).
pub fn leaky_relu(x: &Tensor, slope: f32) -> Result<Tensor> {
    let shape = x.shape().to_vec();
    let _p = profile::scope("leaky_relu_forward", x.backend());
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
    let _p = profile::scope("leaky_relu_backward", x.backend());
    Ok(match views(OP, &[("x", x), ("grad_y", dy)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::leaky_relu::backward(v[0], v[1], slope)),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::leaky_relu::backward(gpu::context()?, v[0], v[1], slope)),
    })
}

/// ReLU: leaky ReLU with slope 0.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    leaky_relu(x, 0.0)
}

fn unary(x: &Tensor, f: gpu::elementwise::Unary) -> Result<Tensor> {
    let shape = x.shape().to_vec();
    let _p = profile::scope("tanh_sigmoid", x.backend());
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(
            shape,
            match f {
                gpu::elementwise::Unary::Tanh => cpu::elementwise::tanh(v),
                gpu::elementwise::Unary::Sigmoid => cpu::elementwise::sigmoid(v),
            },
        ),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::elementwise::unary(gpu::context()?, f, b)),
    })
}

fn unary_backward(op: &'static str, y: &Tensor, dy: &Tensor, f: gpu::elementwise::Unary) -> Result<Tensor> {
    expect_shape(op, "grad_y", dy, y.shape())?;
    let shape = y.shape().to_vec();
    let _p = profile::scope("tanh_sigmoid", y.backend());
    Ok(match views(op, &[("y", y), ("grad_y", dy)])? {
        Views::Cpu(v) => Tensor::from_cpu(
            shape,
            match f {
                gpu::elementwise::Unary::Tanh => cpu::elementwise::tanh_backward(v[0], v[1]),
                gpu::elementwise::Unary::Sigmoid => cpu::elementwise::sigmoid_backward(v[0], v[1]),
            },
        ),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::elementwise::unary_backward(gpu::context()?, f, v[0], v[1])),
    })
}

/// `tanh(x)` over any shape.
pub fn tanh(x: &Tensor) -> Result<Tensor> {
    unary(x, gpu::elementwise::Unary::Tanh)
}

/// Gradient of [`tanh`] from its output `y`: `dy·(1 − y²)`.
pub fn tanh_backward(y: &Tensor, dy: &Tensor) -> Result<Tensor> {
    unary_backward("tanh backward", y, dy, gpu::elementwise::Unary::Tanh)
}

/// `1 / (1 + e^−x)` over any shape.
pub fn sigmoid(x: &Tensor) -> Result<Tensor> {
    unary(x, gpu::elementwise::Unary::Sigmoid)
}

/// Gradient of [`sigmoid`] from its output `y`: `dy·y·(1 − y)`.
pub fn sigmoid_backward(y: &Tensor, dy: &Tensor) -> Result<Tensor> {
    unary_backward("sigmoid backward", y, dy, gpu::elementwise::Unary::Sigmoid)
}

/// `a + alpha·b` (same shapes).
pub fn add_scaled(a: &Tensor, b: &Tensor, alpha: f32) -> Result<Tensor> {
    const OP: &str = "add";
    expect_shape(OP, "b", b, a.shape())?;
    let shape = a.shape().to_vec();
    let _p = profile::scope("add", a.backend());
    Ok(match views(OP, &[("a", a), ("b", b)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::elementwise::zip(v[0], v[1], |a, b| a + alpha * b)),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::elementwise::add(gpu::context()?, v[0], v[1], alpha)),
    })
}

/// `a + b` (same shapes).
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    add_scaled(a, b, 1.0)
}

/// `alpha·x`.
pub fn scale(x: &Tensor, alpha: f32) -> Result<Tensor> {
    let shape = x.shape().to_vec();
    let _p = profile::scope("scale", x.backend());
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu::elementwise::map(v, |x| alpha * x)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::elementwise::scale(gpu::context()?, b, alpha)),
    })
}

/// `acc += x` in place (gradient accumulation; same shapes and backend).
pub fn add_assign(acc: &mut Tensor, x: &Tensor) -> Result<()> {
    const OP: &str = "add_assign";
    expect_shape(OP, "x", x, acc.shape())?;
    crate::tensor::common_backend(OP, &[("acc", acc), ("x", x)])?;
    let _p = profile::scope("grad_accumulate", x.backend());
    match (acc.storage_mut(), x.storage()) {
        (Storage::Cpu(a), Storage::Cpu(b)) => cpu::elementwise::add_assign(a, b),
        (Storage::Gpu(a), Storage::Gpu(b)) => gpu::elementwise::add_assign(gpu::context()?, a, b),
        _ => unreachable!("checked by common_backend"),
    }
    Ok(())
}
