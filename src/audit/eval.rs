//! Running one case: on a backend through `ops`, or through the direct f64 loops.

use super::cases::{Inputs, OpCase, Outputs, ReduceKind, Unary, OPT_LR, OPT_WEIGHT_DECAY};
use super::compare::widen as w;
use crate::cpu::direct;
use crate::nn::optim::{Optimizer, OptimizerKind};
use crate::ops;
use crate::shape::{BatchNorm2d, BnGeom, ConvGeom};
use crate::tape::Param;
use crate::tensor::{Backend, Tensor};
use crate::Result;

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
        OpCase::Linear { x, weight, .. } => {
            let xt = t(x, &inp.x, backend)?;
            let wt = t(weight, &inp.weight, backend)?;
            let bt = inp.bias.as_ref().map(|b| t(&[b.len()], b, backend)).transpose()?;
            let y = ops::linear(&xt, &wt, bt.as_ref())?;
            let dy = t(y.shape(), &inp.grad_y, backend)?;
            out.push(("y", y.to_vec()?));
            out.push(("grad_x", ops::linear_grad_input(&dy, &wt)?.to_vec()?));
            out.push(("grad_weight", ops::linear_grad_weight(&dy, &xt)?.to_vec()?));
            if bt.is_some() {
                out.push(("grad_bias", ops::channel_sum(&dy)?.to_vec()?));
            }
        }
        OpCase::Unary { x, f } => {
            let xt = t(x, &inp.x, backend)?;
            let dy = t(x, &inp.grad_y, backend)?;
            let (y, dx) = match f {
                Unary::Tanh => {
                    let y = ops::tanh(&xt)?;
                    let dx = ops::tanh_backward(&y, &dy)?;
                    (y, dx)
                }
                Unary::Sigmoid => {
                    let y = ops::sigmoid(&xt)?;
                    let dx = ops::sigmoid_backward(&y, &dy)?;
                    (y, dx)
                }
            };
            out.push(("y", y.to_vec()?));
            out.push(("grad_x", dx.to_vec()?));
        }
        OpCase::Reduce { x, f } => {
            let xt = t(x, &inp.x, backend)?;
            let g = t(&[], &inp.grad_y, backend)?;
            let (y, dx) = match f {
                ReduceKind::Sum => (ops::sum(&xt)?, ops::sum_backward(&g, x, 1.0)?),
                ReduceKind::Mean => (ops::mean(&xt)?, ops::sum_backward(&g, x, 1.0 / xt.numel() as f32)?),
                ReduceKind::Mse => {
                    let tt = t(x, &inp.target, backend)?;
                    (ops::mse(&xt, &tt)?, ops::mse_backward(&xt, &tt, &g)?)
                }
                ReduceKind::BceWithLogits => {
                    let tt = t(x, &inp.target, backend)?;
                    (ops::bce_with_logits(&xt, &tt)?, ops::bce_with_logits_backward(&xt, &tt, &g)?)
                }
                ReduceKind::L1 => {
                    let tt = t(x, &inp.target, backend)?;
                    (ops::l1(&xt, &tt)?, ops::l1_backward(&xt, &tt, &g)?)
                }
            };
            out.push(("y", y.to_vec()?));
            out.push(("grad_x", dx.to_vec()?));
        }
        OpCase::Optimizer { len, adam, steps } => {
            let p = Param::new("w", t(&[*len], &inp.x, backend)?);
            let kind = if *adam { OptimizerKind::adam(OPT_LR) } else { OptimizerKind::sgd(OPT_LR) };
            let kind = kind.with_weight_decay(OPT_WEIGHT_DECAY);
            let mut opt = Optimizer::new(kind, vec![p.clone()]);
            p.borrow_mut().grad = Some(t(&[*len], &inp.grad_y, backend)?);
            for _ in 0..*steps {
                opt.step()?;
            }
            let d = p.borrow();
            let w = d.value.to_vec()?;
            out.push(("weight_update", w.iter().zip(&inp.x).map(|(a, b)| a - b).collect()));
            for (name, st) in &d.state {
                out.push((if *name == "m" { "adam_m" } else { "adam_v" }, st.to_vec()?));
            }
        }
        OpCase::Image(c) => out = super::image::on_backend(c, inp, backend)?,
        OpCase::Contrastive(c) => out = super::contrastive::on_backend(c, inp, backend)?,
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

/// Forward and backward of `case` through [`mod@direct`]'s f64 loops.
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
        OpCase::Linear { x, weight, .. } => {
            let (n, i, o) = (x[0], x[1], weight[0]);
            let (xv, wv, dy) = (w(&inp.x), w(&inp.weight), w(&inp.grad_y));
            out.push(("y", direct::linear(&xv, &wv, bias.as_deref(), n, i, o)));
            let (dx, dw, db) = direct::linear_backward(&xv, &wv, &dy, n, i, o);
            out.push(("grad_x", dx));
            out.push(("grad_weight", dw));
            if bias.is_some() {
                out.push(("grad_bias", db));
            }
        }
        OpCase::Unary { f, .. } => {
            let (xv, dy) = (w(&inp.x), w(&inp.grad_y));
            let y: Vec<f64> = match f {
                Unary::Tanh => xv.iter().map(|v| v.tanh()).collect(),
                Unary::Sigmoid => xv.iter().map(|&v| direct::sigmoid(v)).collect(),
            };
            let dx = y
                .iter()
                .zip(&dy)
                .map(|(y, d)| match f {
                    Unary::Tanh => d * (1.0 - y * y),
                    Unary::Sigmoid => d * y * (1.0 - y),
                })
                .collect();
            out.push(("y", y));
            out.push(("grad_x", dx));
        }
        OpCase::Reduce { f, .. } => {
            let (xv, tv, g) = (w(&inp.x), w(&inp.target), inp.grad_y[0] as f64);
            let n = xv.len() as f64;
            let (y, dx) = match f {
                ReduceKind::Sum => (xv.iter().sum(), vec![g; xv.len()]),
                ReduceKind::Mean => (xv.iter().sum::<f64>() / n, vec![g / n; xv.len()]),
                ReduceKind::Mse => direct::mse(&xv, &tv, g),
                ReduceKind::BceWithLogits => direct::bce_with_logits(&xv, &tv, g),
                ReduceKind::L1 => crate::cpu::direct_image::l1(&xv, &tv, g),
            };
            out.push(("y", vec![y]));
            out.push(("grad_x", dx));
        }
        OpCase::Optimizer { adam, steps, .. } => {
            let (x0, g) = (w(&inp.x), w(&inp.grad_y));
            let (lr, wd) = (OPT_LR as f64, OPT_WEIGHT_DECAY as f64);
            let update = |wn: &[f64]| wn.iter().zip(&x0).map(|(a, b)| a - b).collect::<Vec<f64>>();
            if *adam {
                let (wn, m, v) = direct::adam(&x0, &g, lr, 0.5, 0.999, 1e-8, wd, *steps);
                out.push(("weight_update", update(&wn)));
                out.push(("adam_m", m));
                out.push(("adam_v", v));
            } else {
                let mut wn = x0.clone();
                for _ in 0..*steps {
                    wn.iter_mut().zip(&g).for_each(|(w, g)| *w -= lr * (g + wd * *w));
                }
                out.push(("weight_update", update(&wn)));
            }
        }
        OpCase::Image(c) => out = super::image::direct(c, inp),
        OpCase::Contrastive(c) => out = super::contrastive::direct(c, inp)?,
    }
    Ok(out)
}
