//! The reverse walk of the tape.
//!
//! Each node's backward sends its input gradients to a [`Sink`]: straight into the
//! gradient slots on the sequential walk, or, for the two branches of a [`Tape::fork`]
//! walked at once, into the branch's own slots, with what leaves the branch (gradients
//! of the forking tape's vars, of parameters, of kept leaves) held back and applied after
//! both, the right branch's first — the order the sequential walk adds them in, so the
//! sums are the same bits.

use super::fork::{self, Region};
use super::sink::{accumulate, Sink};
use super::Param;
use super::{Op, Tape, Var};
use crate::error::{shape_err, Result};
use crate::ops;
use crate::tensor::Tensor;

/// The sequential walk's sink: every slot of the tape, parameters updated at once.
struct Direct<'a> {
    grads: &'a mut [Option<Tensor>],
    leaves: &'a mut Vec<(Var, Tensor)>,
}

impl Sink for Direct<'_> {
    fn var(&mut self, v: Var, g: Tensor) -> Result<()> {
        accumulate(&mut self.grads[v.0], g)
    }
    fn param(&mut self, p: &Param, g: Tensor) -> Result<()> {
        accumulate(&mut p.borrow_mut().grad, g)
    }
    fn leaf(&mut self, v: Var, g: Tensor) {
        self.leaves.push((v, g));
    }
}

impl Tape<'_> {
    /// Backpropagates the scalar `loss` into every parameter on the tape: each
    /// parameter's gradient grows by ∂loss/∂parameter.
    pub fn backward(&mut self, loss: Var) -> Result<()> {
        self.backward_for(loss, |_| true)
    }

    /// As [`Tape::backward`], but only into the parameters `want` accepts; gradients
    /// that lead only to other parameters are not computed.
    pub fn backward_for(&mut self, loss: Var, want: impl Fn(&Param) -> bool) -> Result<()> {
        if self.branch {
            return shape_err("backward", "called inside a fork's branch; call it on the tape that forked");
        }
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
        let mut leaves = Vec::new();
        let mut grads: Vec<Option<Tensor>> = (0..n).map(|_| None).collect();
        grads[loss.0] = Some(Tensor::new(&[], vec![1.0], self.value(loss).backend())?);
        let mut i = n;
        while i > 0 {
            // a fork's two branches at once, when the loss lies past both (and nothing to
            // do where no node of theirs leads to what is wanted)
            if let Some(r) = self.forks.iter().find(|r| r.end == i).copied() {
                if needed[r.start..r.end].contains(&true) {
                    self.backward_region(r, &mut grads, &needed, &mut leaves)?;
                }
                i = r.start;
                continue;
            }
            i -= 1;
            let Some(g) = grads[i].take() else { continue };
            if needed[i] {
                self.backprop(i, g, &needed, &mut Direct { grads: &mut grads, leaves: &mut leaves })?;
            }
        }
        self.leaf_grads = leaves;
        Ok(())
    }

    /// Walks the region's two branches at once ([`fork::run_pair`]), then applies what
    /// they held back: the right branch's first, each in its own walk's order.
    fn backward_region(
        &self,
        r: Region,
        grads: &mut [Option<Tensor>],
        needed: &[bool],
        leaves: &mut Vec<(Var, Tensor)>,
    ) -> Result<()> {
        let (head, rest) = grads.split_at_mut(r.start);
        let (lg, rg) = rest[..r.end - r.start].split_at_mut(r.mid - r.start);
        let walk = |lo: usize, slots: &mut [Option<Tensor>]| -> Result<Vec<fork::Held>> {
            let mut sink = fork::BranchSink { lo, slots, held: Vec::new() };
            for i in (lo..lo + sink.slots.len()).rev() {
                let Some(g) = sink.slots[i - lo].take() else { continue };
                if needed[i] {
                    self.backprop(i, g, needed, &mut sink)?;
                }
            }
            Ok(sink.held)
        };
        let (hl, hr) = match fork::branch_pools(self.backend, false) {
            Some(pools) => fork::run_pair(pools, || walk(r.start, lg), || walk(r.mid, rg)),
            // backward runs on one thread (the fork ran on more): one branch after the other
            None => (walk(r.start, lg), walk(r.mid, rg)),
        };
        let mut direct = Direct { grads: head, leaves };
        for h in hr?.into_iter().chain(hl?) {
            h.apply(&mut direct)?;
        }
        Ok(())
    }

    /// Node `i`'s backward: the gradients of its inputs `needed` marks, given its own `g`.
    fn backprop(&self, i: usize, g: Tensor, needed: &[bool], sink: &mut impl Sink) -> Result<()> {
        let need = |v: &Var| needed[v.0];
        match &self.node(Var(i)).op {
            Op::Leaf => sink.leaf(Var(i), g),
            Op::Param(p) => sink.param(p, g)?,
            Op::Conv2d { x, w, b, p } => {
                let (xv, wv) = (self.value(*x), self.value(*w));
                if need(x) {
                    sink.var(*x, ops::conv2d_grad_input(xv.shape(), &wv, &g, p)?)?;
                }
                if need(w) {
                    sink.var(*w, ops::conv2d_grad_weight(&xv, &g, wv.shape(), p)?)?;
                }
                if let Some(b) = b.filter(need) {
                    sink.var(b, ops::channel_sum(&g)?)?;
                }
            }
            Op::ConvTranspose2d { x, w, b, p } => {
                let (xv, wv) = (self.value(*x), self.value(*w));
                if need(x) {
                    sink.var(*x, ops::conv_transpose2d_grad_input(xv.shape(), &wv, &g, p)?)?;
                }
                if need(w) {
                    sink.var(*w, ops::conv_transpose2d_grad_weight(&xv, &g, wv.shape(), p)?)?;
                }
                if let Some(b) = b.filter(need) {
                    sink.var(b, ops::channel_sum(&g)?)?;
                }
            }
            Op::BatchNorm2d { x, gamma, beta, saved, mode } => {
                let r = ops::batch_norm2d_backward(&self.value(*x), &g, &self.value(*gamma), saved, *mode)?;
                for (v, t) in [(x, r.x), (gamma, r.weight), (beta, r.bias)] {
                    if need(v) {
                        sink.var(*v, t)?;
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
                        sink.var(*v, t)?;
                    }
                }
            }
            Op::LeakyRelu { x, slope } => {
                let dx = ops::leaky_relu_backward(&self.value(*x), &g, *slope)?;
                sink.var(*x, dx)?;
            }
            Op::Tanh { x } => {
                let dx = ops::tanh_backward(&self.value(Var(i)), &g)?;
                sink.var(*x, dx)?;
            }
            Op::Sigmoid { x } => {
                let dx = ops::sigmoid_backward(&self.value(Var(i)), &g)?;
                sink.var(*x, dx)?;
            }
            Op::Add { a, b } => {
                if need(a) && need(b) {
                    let gc = g.clone();
                    sink.var(*a, gc)?;
                    sink.var(*b, g)?;
                } else {
                    sink.var(if need(a) { *a } else { *b }, g)?;
                }
            }
            Op::Scale { x, alpha } => sink.var(*x, ops::scale(&g, *alpha)?)?,
            Op::Linear { x, w, b } => {
                let (xv, wv) = (self.value(*x), self.value(*w));
                if need(x) {
                    sink.var(*x, ops::linear_grad_input(&g, &wv)?)?;
                }
                if need(w) {
                    sink.var(*w, ops::linear_grad_weight(&g, &xv)?)?;
                }
                if let Some(b) = b.filter(need) {
                    sink.var(b, ops::channel_sum(&g)?)?;
                }
            }
            Op::Mse { a, b } => {
                let da = ops::mse_backward(&self.value(*a), &self.value(*b), &g)?;
                if need(b) {
                    sink.var(*b, ops::scale(&da, -1.0)?)?;
                }
                if need(a) {
                    sink.var(*a, da)?;
                }
            }
            Op::Bce { x, target } => {
                sink.var(*x, ops::bce_with_logits_backward(&self.value(*x), target, &g)?)?;
            }
            Op::Sum { x, alpha } => {
                let shape = self.value(*x).shape().to_vec();
                sink.var(*x, ops::sum_backward(&g, &shape, *alpha)?)?;
            }
            Op::Reshape { x } => {
                let shape = self.value(*x).shape().to_vec();
                sink.var(*x, g.reshape(&shape)?)?;
            }
            Op::Image(op) => {
                for (v, t) in op.backward(self, g, &need)? {
                    sink.var(v, t)?;
                }
            }
            Op::Contrastive(op) => {
                let (v, t) = op.backward(self, g)?;
                sink.var(v, t)?;
            }
        }
        Ok(())
    }
}
