//! Running one case: on a backend through `ops`, or through the direct f64 loops.

use super::cases::{Inputs, OpCase};
use crate::cpu::direct;
use crate::ops;
use crate::shape::{BatchNorm2d, BnGeom, ConvGeom};
use crate::tensor::{Backend, Tensor};
use crate::Result;

/// Named results, in the names golden files use (`y`, `grad_x`, `grad_weight`,
/// `grad_bias`, `new_running_mean`, `new_running_var`).
pub type Outputs<T> = Vec<(&'static str, Vec<T>)>;

fn t(shape: &[usize], v: &[f32], b: Backend) -> Result<Tensor> {
    Tensor::new(shape, v.to_vec(), b)
}

/// Forward and backward of `case` on `backend`.
pub fn on_backend(case: &OpCase, inp: &Inputs, backend: Backend) -> Result<Outputs<f32>> {
    let mut out: Outputs<f32> = Vec::new();
    match case {
        OpCase::Conv2d { x, weight, p, .. } => {
            let xt = t(x, &inp.x, backend)?;
            let wt = t(weight, &inp.weight, backend)?;
            let bt = inp.bias.as_ref().map(|b| t(&[b.len()], b, backend)).transpose()?;
            let y = ops::conv2d(&xt, &wt, bt.as_ref(), p)?;
            let dy = t(y.shape(), &inp.grad_y, backend)?;
            let g = ops::conv2d_backward(&xt, &wt, &dy, bt.is_some(), p)?;
            push_conv(&mut out, y, g)?;
        }
        OpCase::ConvTranspose2d { x, weight, p, .. } => {
            let xt = t(x, &inp.x, backend)?;
            let wt = t(weight, &inp.weight, backend)?;
            let bt = inp.bias.as_ref().map(|b| t(&[b.len()], b, backend)).transpose()?;
            let y = ops::conv_transpose2d(&xt, &wt, bt.as_ref(), p)?;
            let dy = t(y.shape(), &inp.grad_y, backend)?;
            let g = ops::conv_transpose2d_backward(&xt, &wt, &dy, bt.is_some(), p)?;
            push_conv(&mut out, y, g)?;
        }
        OpCase::BatchNorm2d { x, eps, momentum, mode, .. } => {
            let c = [x[1]];
            let xt = t(x, &inp.x, backend)?;
            let gamma = t(&c, &inp.weight, backend)?;
            let beta = t(&c, inp.bias.as_deref().unwrap_or(&[]), backend)?;
            let mut rm = t(&c, &inp.running_mean, backend)?;
            let mut rv = t(&c, &inp.running_var, backend)?;
            let p = BatchNorm2d { eps: *eps, momentum: *momentum };
            let (y, saved) = ops::batch_norm2d(&xt, &gamma, &beta, &mut rm, &mut rv, &p, *mode)?;
            let dy = t(x, &inp.grad_y, backend)?;
            let g = ops::batch_norm2d_backward(&xt, &dy, &gamma, &saved, *mode)?;
            out.push(("y", y.to_vec()?));
            out.push(("new_running_mean", rm.to_vec()?));
            out.push(("new_running_var", rv.to_vec()?));
            out.push(("grad_x", g.x.to_vec()?));
            out.push(("grad_weight", g.weight.to_vec()?));
            out.push(("grad_bias", g.bias.to_vec()?));
        }
        OpCase::LeakyRelu { x, slope } => {
            let xt = t(x, &inp.x, backend)?;
            let y = ops::leaky_relu(&xt, *slope)?;
            let dy = t(x, &inp.grad_y, backend)?;
            out.push(("y", y.to_vec()?));
            out.push(("grad_x", ops::leaky_relu_backward(&xt, &dy, *slope)?.to_vec()?));
        }
    }
    Ok(out)
}

fn push_conv(out: &mut Outputs<f32>, y: Tensor, g: ops::ConvGrads) -> Result<()> {
    out.push(("y", y.to_vec()?));
    out.push(("grad_x", g.x.to_vec()?));
    out.push(("grad_weight", g.weight.to_vec()?));
    if let Some(b) = g.bias {
        out.push(("grad_bias", b.to_vec()?));
    }
    Ok(())
}

fn w(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Forward and backward of `case` through [`direct`]'s f64 loops.
pub fn direct(case: &OpCase, inp: &Inputs) -> Result<Outputs<f64>> {
    let mut out: Outputs<f64> = Vec::new();
    let bias = inp.bias.as_deref().map(w);
    match case {
        OpCase::Conv2d { x, weight, p, .. } => {
            let g = ConvGeom::conv2d(x, weight, None, p)?;
            let (xv, wv, dy) = (w(&inp.x), w(&inp.weight), w(&inp.grad_y));
            out.push(("y", direct::conv_forward(&g, &xv, &wv, bias.as_deref())));
            out.push(("grad_x", direct::conv_backward_data(&g, &dy, &wv, None)));
            out.push(("grad_weight", direct::conv_backward_filter(&g, &xv, &dy)));
            if bias.is_some() {
                out.push(("grad_bias", direct::channel_sum(&dy, g.n, g.c_out, g.ho * g.wo)));
            }
        }
        OpCase::ConvTranspose2d { x, weight, p, .. } => {
            let g = ConvGeom::conv_transpose2d(x, weight, None, p)?;
            let (xv, wv, dy) = (w(&inp.x), w(&inp.weight), w(&inp.grad_y));
            out.push(("y", direct::conv_backward_data(&g, &xv, &wv, bias.as_deref())));
            out.push(("grad_x", direct::conv_forward(&g, &dy, &wv, None)));
            out.push(("grad_weight", direct::conv_backward_filter(&g, &dy, &xv)));
            if bias.is_some() {
                out.push(("grad_bias", direct::channel_sum(&dy, g.n, g.c_in, g.h * g.w)));
            }
        }
        OpCase::BatchNorm2d { x, eps, momentum, mode, .. } => {
            let g = BnGeom::new(x, &[], *mode)?;
            let (xv, gamma, dy) = (w(&inp.x), w(&inp.weight), w(&inp.grad_y));
            let (rm, rv) = (w(&inp.running_mean), w(&inp.running_var));
            let beta = bias.unwrap_or_default();
            let r = direct::batch_norm(&g, &xv, &gamma, &beta, &rm, &rv, *eps as f64, *momentum as f64, *mode);
            let stats = match mode {
                crate::shape::Mode::Train => direct::channel_stats(&g, &xv),
                crate::shape::Mode::Eval => rm.iter().copied().zip(rv.iter().copied()).collect(),
            };
            let (dx, dg, db) = direct::batch_norm_backward(&g, &xv, &dy, &gamma, &stats, *eps as f64, *mode);
            out.push(("y", r.y));
            out.push(("new_running_mean", r.running_mean));
            out.push(("new_running_var", r.running_var));
            out.push(("grad_x", dx));
            out.push(("grad_weight", dg));
            out.push(("grad_bias", db));
        }
        OpCase::LeakyRelu { slope, .. } => {
            let (xv, dy) = (w(&inp.x), w(&inp.grad_y));
            out.push(("y", direct::leaky_relu(&xv, *slope as f64)));
            out.push(("grad_x", direct::leaky_relu_backward(&xv, &dy, *slope as f64)));
        }
    }
    Ok(out)
}
