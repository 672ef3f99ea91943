//! Reductions to a scalar (shape `[]`) and the losses: mean-squared error, mean
//! absolute error (L1) and binary cross-entropy with logits, each with its gradient.

use super::{expect_shape, views, Views};
use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu::{self, loss::Reduce};
use crate::tensor::{Storage, Tensor};

fn scalar_cpu(v: f32) -> Tensor {
    Tensor::from_cpu(vec![], vec![v])
}

/// `scale·Σ term(a, b)`; the CPU computes the same with its own mean for the losses.
fn reduce(op: &'static str, kind: Reduce, a: &Tensor, b: Option<&Tensor>, scale: f32) -> Result<Tensor> {
    let _p = crate::profile::scope("loss", a.backend());
    if a.numel() == 0 {
        return shape_err(op, format!("input {:?} is empty", a.shape()));
    }
    if let Some(b) = b {
        expect_shape(op, "target", b, a.shape())?;
    }
    let ts: Vec<(&str, &Tensor)> = std::iter::once(("input", a)).chain(b.map(|b| ("target", b))).collect();
    Ok(match views(op, &ts)? {
        Views::Cpu(v) => scalar_cpu(match kind {
            Reduce::Sum => cpu::loss::sum(v[0]) * scale,
            Reduce::SquaredError => cpu::loss::mse(v[0], v[1]),
            Reduce::Bce => cpu::loss::bce_with_logits(v[0], v[1]),
            Reduce::AbsError => cpu::loss::l1(v[0], v[1]),
        }),
        Views::Gpu(v) => {
            Tensor::from_gpu(vec![], gpu::loss::reduce(gpu::context()?, kind, v[0], v.get(1).copied(), scale))
        }
    })
}

/// `Σ x` → `[]`.
pub fn sum(x: &Tensor) -> Result<Tensor> {
    reduce("sum", Reduce::Sum, x, None, 1.0)
}

/// `mean(x)` → `[]`.
pub fn mean(x: &Tensor) -> Result<Tensor> {
    reduce("mean", Reduce::Sum, x, None, 1.0 / x.numel().max(1) as f32)
}

/// Backward of `alpha·Σ x`: `alpha·g` broadcast to `shape` (g: `[]`).
pub fn sum_backward(g: &Tensor, shape: &[usize], alpha: f32) -> Result<Tensor> {
    let len = shape.iter().product();
    let _p = crate::profile::scope("loss", g.backend());
    Ok(match g.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape.to_vec(), cpu::elementwise::broadcast(v[0], alpha, len)),
        Storage::Gpu(b) => {
            Tensor::from_gpu(shape.to_vec(), gpu::elementwise::broadcast(gpu::context()?, b, alpha, len))
        }
    })
}

/// `mean((a − b)²)` over all elements → `[]`.
pub fn mse(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    reduce("mse", Reduce::SquaredError, a, Some(b), 1.0 / a.numel().max(1) as f32)
}

/// `mean(max(x, 0) − x·t + log(1 + e^−|x|))`: binary cross-entropy of logits `x` against
/// targets `t` (same shape) in its numerically stable form → `[]`.
pub fn bce_with_logits(x: &Tensor, t: &Tensor) -> Result<Tensor> {
    reduce("bce_with_logits", Reduce::Bce, x, Some(t), 1.0 / x.numel().max(1) as f32)
}

fn loss_backward(op: &'static str, kind: Reduce, a: &Tensor, b: &Tensor, g: &Tensor) -> Result<Tensor> {
    expect_shape(op, "target", b, a.shape())?;
    expect_shape(op, "upstream gradient", g, &[])?;
    let n = a.numel() as f32;
    let _p = crate::profile::scope("loss", a.backend());
    Ok(match views(op, &[("input", a), ("target", b), ("upstream gradient", g)])? {
        Views::Cpu(v) => Tensor::from_cpu(
            a.shape().to_vec(),
            match kind {
                Reduce::SquaredError => cpu::loss::mse_backward(v[0], v[1], v[2][0]),
                Reduce::AbsError => cpu::loss::l1_backward(v[0], v[1], v[2][0]),
                _ => cpu::loss::bce_with_logits_backward(v[0], v[1], v[2][0]),
            },
        ),
        Views::Gpu(v) => {
            Tensor::from_gpu(a.shape().to_vec(), gpu::loss::backward(gpu::context()?, kind, v[0], v[1], v[2], 1.0 / n))
        }
    })
}

/// Gradient of [`mse`] with respect to `a` times the upstream `g: []` (with respect to `b`
/// it is the negative).
pub fn mse_backward(a: &Tensor, b: &Tensor, g: &Tensor) -> Result<Tensor> {
    loss_backward("mse backward", Reduce::SquaredError, a, b, g)
}

/// Gradient of [`bce_with_logits`] with respect to the logits, times `g: []`.
pub fn bce_with_logits_backward(x: &Tensor, t: &Tensor, g: &Tensor) -> Result<Tensor> {
    loss_backward("bce_with_logits backward", Reduce::Bce, x, t, g)
}

/// `mean(|a − b|)` over all elements → `[]`.
pub fn l1(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    reduce("l1", Reduce::AbsError, a, Some(b), 1.0 / a.numel().max(1) as f32)
}

/// Gradient of [`l1`] with respect to `a` times the upstream `g: []`: `g·sign(a − b)/N`,
/// 0 where a = b (with respect to `b` it is the negative).
pub fn l1_backward(a: &Tensor, b: &Tensor, g: &Tensor) -> Result<Tensor> {
    loss_backward("l1 backward", Reduce::AbsError, a, b, g)
}
