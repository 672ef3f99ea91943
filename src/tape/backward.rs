//! The reverse walk of the tape.

use super::{Op, Tape, Var};
use crate::error::{shape_err, Result};
use crate::nn::param::Param;
use crate::ops;
use crate::tensor::Tensor;

/// Adds `g` into `slot` (a value used twice gets the sum of its gradients).
fn accumulate(slot: &mut Option<Tensor>, g: Tensor) -> Result<()> {
    match slot {
        Some(acc) => ops::add_assign(acc, &g),
        None => {
            *slot = Some(g);
            Ok(())
        }
    }
}

impl Tape {
    /// Backpropagates the scalar `loss` into every parameter on the tape: each
    /// parameter's gradient grows by ∂loss/∂parameter.
    pub fn backward(&mut self, loss: Var) -> Result<()> {
        self.backward_for(loss, |_| true)
    }

    /// As [`Tape::backward`], but only into the parameters `want` accepts; gradients
    /// that lead only to other parameters are not computed.
    pub fn backward_for(&mut self, loss: Var, want: impl Fn(&Param) -> bool) -> Result<()> {
        let n = loss.0 + 1;
        if self.value(loss).numel() != 1 {
            return shape_err(
                "backward",
                format!("the loss must be a scalar, got shape {:?}", self.value(loss).shape()),
            );
        }
        // which nodes lead to a wanted parameter or a leaf that keeps its gradient
        let mut needed = vec![false; n];
        for i in 0..n {
            let node = &self.nodes[i];
            needed[i] = match &node.op {
                Op::Param(p) => want(p),
                Op::Leaf => node.keep_grad,
                op => op.inputs().iter().any(|v| needed[v.0]),
            };
        }
        self.leaf_grads.clear();
        let mut grads: Vec<Option<Tensor>> = (0..n).map(|_| None).collect();
        grads[loss.0] = Some(Tensor::new(&[], vec![1.0], self.value(loss).backend())?);
        for i in (0..n).rev() {
            let Some(g) = grads[i].take() else { continue };
            if !needed[i] {
                continue;
            }
            let need = |v: &Var| needed[v.0];
            match &self.nodes[i].op {
                Op::Leaf => self.leaf_grads.push((Var(i), g)),
                Op::Param(p) => accumulate(&mut p.borrow_mut().grad, g)?,
                Op::Conv2d { x, w, b, p } => {
                    let (xv, wv) = (self.value(*x), self.value(*w));
                    if need(x) {
                        accumulate(&mut grads[x.0], ops::conv2d_grad_input(xv.shape(), &wv, &g, p)?)?;
                    }
                    if need(w) {
                        accumulate(&mut grads[w.0], ops::conv2d_grad_weight(&xv, &g, wv.shape(), p)?)?;
                    }
                    if let Some(b) = b.filter(need) {
                        accumulate(&mut grads[b.0], ops::channel_sum(&g)?)?;
                    }
                }
                Op::ConvTranspose2d { x, w, b, p } => {
                    let (xv, wv) = (self.value(*x), self.value(*w));
                    if need(x) {
                        accumulate(&mut grads[x.0], ops::conv_transpose2d_grad_input(xv.shape(), &wv, &g, p)?)?;
                    }
                    if need(w) {
                        accumulate(&mut grads[w.0], ops::conv_transpose2d_grad_weight(&xv, &g, wv.shape(), p)?)?;
                    }
                    if let Some(b) = b.filter(need) {
                        accumulate(&mut grads[b.0], ops::channel_sum(&g)?)?;
                    }
                }
                Op::BatchNorm2d { x, gamma, beta, saved, mode } => {
                    let r = ops::batch_norm2d_backward(&self.value(*x), &g, &self.value(*gamma), saved, *mode)?;
                    for (v, t) in [(x, r.x), (gamma, r.weight), (beta, r.bias)] {
                        if need(v) {
                            accumulate(&mut grads[v.0], t)?;
                        }
                    }
                }
                Op::BatchNorm2dAct { x, gamma, beta, saved, mode, slope } => {
                    let r = ops::batch_norm2d_act_backward(
                        &self.value(*x),
                        &self.value(Var(i)),
                        &g,
                        &self.value(*gamma),
                        saved,
                        *mode,
                        *slope,
                    )?;
                    for (v, t) in [(x, r.x), (gamma, r.weight), (beta, r.bias)] {
                        if need(v) {
                            accumulate(&mut grads[v.0], t)?;
                        }
                    }
                }
                Op::LeakyRelu { x, slope } => {
                    let dx = ops::leaky_relu_backward(&self.value(*x), &g, *slope)?;
                    accumulate(&mut grads[x.0], dx)?;
                }
                Op::Tanh { x } => {
                    let dx = ops::tanh_backward(&self.value(Var(i)), &g)?;
                    accumulate(&mut grads[x.0], dx)?;
                }
                Op::Sigmoid { x } => {
                    let dx = ops::sigmoid_backward(&self.value(Var(i)), &g)?;
                    accumulate(&mut grads[x.0], dx)?;
                }
                Op::Add { a, b } => {
                    if need(a) && need(b) {
                        let gc = g.clone();
                        accumulate(&mut grads[a.0], gc)?;
                        accumulate(&mut grads[b.0], g)?;
                    } else {
                        accumulate(&mut grads[if need(a) { a.0 } else { b.0 }], g)?;
                    }
                }
                Op::Scale { x, alpha } => accumulate(&mut grads[x.0], ops::scale(&g, *alpha)?)?,
                Op::Linear { x, w, b } => {
                    let (xv, wv) = (self.value(*x), self.value(*w));
                    if need(x) {
                        accumulate(&mut grads[x.0], ops::linear_grad_input(&g, &wv)?)?;
                    }
                    if need(w) {
                        accumulate(&mut grads[w.0], ops::linear_grad_weight(&g, &xv)?)?;
                    }
                    if let Some(b) = b.filter(need) {
                        accumulate(&mut grads[b.0], ops::channel_sum(&g)?)?;
                    }
                }
                Op::Mse { a, b } => {
                    let da = ops::mse_backward(&self.value(*a), &self.value(*b), &g)?;
                    if need(b) {
                        accumulate(&mut grads[b.0], ops::scale(&da, -1.0)?)?;
                    }
                    if need(a) {
                        accumulate(&mut grads[a.0], da)?;
                    }
                }
                Op::Bce { x, target } => {
                    accumulate(&mut grads[x.0], ops::bce_with_logits_backward(&self.value(*x), target, &g)?)?;
                }
                Op::Sum { x, alpha } => {
                    let shape = self.value(*x).shape().to_vec();
                    accumulate(&mut grads[x.0], ops::sum_backward(&g, &shape, *alpha)?)?;
                }
                Op::Reshape { x } => {
                    let shape = self.value(*x).shape().to_vec();
                    accumulate(&mut grads[x.0], g.reshape(&shape)?)?;
                }
                Op::Image(op) => {
                    for (v, t) in op.backward(self, g, &need)? {
                        accumulate(&mut grads[v.0], t)?;
                    }
                }
            }
        }
        Ok(())
    }
}
