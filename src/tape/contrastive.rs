//! Contrastive-descriptor ops on the tape: row-wise L2 normalisation, the scaled
//! similarity matrix `a·bᵀ/τ` (the tape's [`Tape::linear`] and [`Tape::scale`], not a
//! kernel of its own) and the row-wise softmax cross-entropy with index or multi-positive
//! targets: together, InfoNCE and the supervised contrastive loss; and the multi-similarity
//! loss over a similarity matrix.
//!
//! They are recorded as one [`Op::Contrastive`](super::Op) variant, like the image ops.

use super::{Op, Tape, Var};
use crate::error::{shape_err, Result};
use crate::ops;
use crate::ops::{MultiSimilarity, SoftmaxCrossEntropy};
use crate::tensor::Tensor;

/// The vars a contrastive op reads, as `&` or `&mut` references (one list for both).
macro_rules! contrastive_inputs {
    ($op:expr) => {
        match $op {
            ContrastiveOp::L2Normalize { x, .. } => vec![x],
            ContrastiveOp::SoftmaxCrossEntropy { logits, .. } => vec![logits],
            ContrastiveOp::MultiSimilarity { sim, .. } => vec![sim],
        }
    };
}

/// A recorded contrastive op and what its backward needs.
pub(crate) enum ContrastiveOp {
    L2Normalize { x: Var, eps: f32 },
    SoftmaxCrossEntropy { logits: Var, p: SoftmaxCrossEntropy },
    MultiSimilarity { sim: Var, p: MultiSimilarity },
}

impl ContrastiveOp {
    /// The vars this op reads.
    pub(crate) fn input_refs(&self) -> Vec<&Var> {
        contrastive_inputs!(self)
    }

    /// The vars this op reads, to renumber them.
    pub(crate) fn inputs_mut(&mut self) -> Vec<&mut Var> {
        contrastive_inputs!(self)
    }

    /// The gradient of the op's one input, given the upstream `g`.
    pub(crate) fn backward(&self, tape: &Tape, g: Tensor) -> Result<(Var, Tensor)> {
        Ok(match self {
            ContrastiveOp::L2Normalize { x, eps } => (*x, ops::l2_normalize_backward(&tape.value(*x), &g, *eps)?),
            ContrastiveOp::SoftmaxCrossEntropy { logits, p } => {
                (*logits, ops::softmax_cross_entropy_backward(&tape.value(*logits), p, &g)?)
            }
            ContrastiveOp::MultiSimilarity { sim, p } => {
                (*sim, ops::multi_similarity_backward(&tape.value(*sim), p, &g)?)
            }
        })
    }
}

impl Tape<'_> {
    /// Row-wise L2 normalisation of x: `[N, D]`, `x / max(‖x_row‖, eps)` (PyTorch's
    /// `F.normalize`; [`crate::shape::L2_NORMALIZE_EPS`] is its default eps).
    pub fn l2_normalize(&mut self, x: Var, eps: f32) -> Result<Var> {
        let y = ops::l2_normalize(&self.value(x), eps)?;
        Ok(self.push(y, Op::Contrastive(ContrastiveOp::L2Normalize { x, eps })))
    }

    /// The similarity matrix `a·bᵀ / temperature`: a `[N, D]`, b `[M, D]` → `[N, M]` (of
    /// cosines over τ when both are [`Tape::l2_normalize`]d). It is [`Tape::linear`] with b as
    /// the weight, whose backward gives both gradients (`dS·b` and `dSᵀ·a`, summed when a and
    /// b are one var), then [`Tape::scale`]. `temperature` must be finite and > 0.
    pub fn similarity(&mut self, a: Var, b: Var, temperature: f32) -> Result<Var> {
        if !(temperature > 0.0 && temperature.is_finite()) {
            return shape_err(
                "similarity",
                format!("temperature must be finite and > 0 (e.g. 0.07), got {temperature}"),
            );
        }
        const OP: &str = "similarity";
        let (_, da) = crate::shape::rows(OP, "a", self.value(a).shape())?;
        let (_, db) = crate::shape::rows(OP, "b", self.value(b).shape())?;
        if da != db {
            let (sa, sb) = (self.value(a).shape().to_vec(), self.value(b).shape().to_vec());
            return shape_err(OP, format!("a {sa:?} and b {sb:?} must have the same row length D ([N, D] and [M, D])"));
        }
        let s = self.linear(a, b, None)?;
        self.scale(s, 1.0 / temperature)
    }

    /// Row-wise softmax cross-entropy of logits `[N, M]` → `[]` (see
    /// [`ops::softmax_cross_entropy`]): one target column per row, or a set of positives per
    /// row, and optionally each row's self-pair left out.
    pub fn softmax_cross_entropy(&mut self, logits: Var, p: &SoftmaxCrossEntropy) -> Result<Var> {
        let y = ops::softmax_cross_entropy(&self.value(logits), p)?;
        Ok(self.push(y, Op::Contrastive(ContrastiveOp::SoftmaxCrossEntropy { logits, p: p.clone() })))
    }

    /// The multi-similarity loss of similarities `sim: [N, M]` → `[]` (see
    /// [`ops::multi_similarity`]; cosines when both sides were [`Tape::l2_normalize`]d and
    /// compared by [`Tape::similarity`] at temperature 1).
    pub fn multi_similarity(&mut self, sim: Var, p: &MultiSimilarity) -> Result<Var> {
        let y = ops::multi_similarity(&self.value(sim), p)?;
        Ok(self.push(y, Op::Contrastive(ContrastiveOp::MultiSimilarity { sim, p: p.clone() })))
    }
}
