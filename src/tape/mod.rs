//! The autograd tape (README § The tape: training without a framework).
//!
//! Every op runs at once and is recorded in execution order with what its
//! backward needs; [`Tape::backward`] walks the records once in reverse and adds
//! each gradient into its inputs, so a value used twice gets the sum. No graph
//! search is needed, only a forward pass over the records to mark which ones
//! lead to a parameter that wants a gradient, so nothing else is computed.

mod backward;
mod contrastive;
mod fork;
mod image;
pub mod param;
mod sink;

use crate::error::{shape_err, Result};
use crate::ops::{self, BnSaved};
use crate::shape::{BatchNorm2d, Conv2d, ConvTranspose2d, Mode};
use crate::tensor::{Backend, Tensor};
pub use param::{Param, ParamData};
use std::ops::Deref;
use std::sync::{Arc, RwLockReadGuard};

/// A value recorded on a tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Var(pub(crate) usize);

/// The recorded op of a node and the inputs its backward needs.
pub(crate) enum Op {
    /// An input or a detached value: gradients stop here (kept if `requires_grad`).
    Leaf,
    Param(Param),
    Conv2d {
        x: Var,
        w: Var,
        b: Option<Var>,
        p: Conv2d,
    },
    ConvTranspose2d {
        x: Var,
        w: Var,
        b: Option<Var>,
        p: ConvTranspose2d,
    },
    BatchNorm2d {
        x: Var,
        gamma: Var,
        beta: Var,
        saved: BnSaved,
        mode: Mode,
    },
    /// Batch norm then leaky ReLU (slope ≥ 0); backward reads this node's output.
    BatchNorm2dAct {
        x: Var,
        gamma: Var,
        beta: Var,
        saved: BnSaved,
        mode: Mode,
        slope: f32,
    },
    LeakyRelu {
        x: Var,
        slope: f32,
    },
    Tanh {
        x: Var,
    },
    Sigmoid {
        x: Var,
    },
    Add {
        a: Var,
        b: Var,
    },
    Scale {
        x: Var,
        alpha: f32,
    },
    Linear {
        x: Var,
        w: Var,
        b: Option<Var>,
    },
    Mse {
        a: Var,
        b: Var,
    },
    Bce {
        x: Var,
        target: Arc<Tensor>,
    },
    /// `alpha·Σ x` (sum: 1, mean: 1/N).
    Sum {
        x: Var,
        alpha: f32,
    },
    Reshape {
        x: Var,
    },
    /// Augmentation, patch normalisation, upsampling and L1 (tape/image.rs).
    Image(image::ImageOp),
    /// L2 normalisation and softmax cross-entropy (tape/contrastive.rs).
    Contrastive(contrastive::ContrastiveOp),
}

/// The vars an op reads, as references: one list for [`Op::inputs`] and [`Op::inputs_mut`]
/// (`$opt` turns the optional bias's `&Option<Var>` into `Option<&Var>`, `$image` names the
/// image and contrastive ops' own lists).
macro_rules! op_inputs {
    ($op:expr, $opt:ident, $image:ident) => {
        match $op {
            Op::Leaf | Op::Param(_) => vec![],
            Op::Conv2d { x, w, b, .. } | Op::ConvTranspose2d { x, w, b, .. } | Op::Linear { x, w, b } => {
                [Some(x), Some(w), b.$opt()].into_iter().flatten().collect()
            }
            Op::BatchNorm2d { x, gamma, beta, .. } | Op::BatchNorm2dAct { x, gamma, beta, .. } => {
                vec![x, gamma, beta]
            }
            Op::Add { a, b } | Op::Mse { a, b } => vec![a, b],
            Op::LeakyRelu { x, .. }
            | Op::Tanh { x }
            | Op::Sigmoid { x }
            | Op::Scale { x, .. }
            | Op::Bce { x, .. }
            | Op::Sum { x, .. }
            | Op::Reshape { x } => vec![x],
            Op::Image(op) => op.$image(),
            Op::Contrastive(op) => op.$image(),
        }
    };
}

impl Op {
    /// The vars this op reads.
    pub(crate) fn inputs(&self) -> Vec<Var> {
        let refs: Vec<&Var> = op_inputs!(self, as_ref, input_refs);
        refs.into_iter().copied().collect()
    }

    /// The vars this op reads, to renumber them ([`Tape::fork`] appends a branch's nodes
    /// after the other's).
    pub(crate) fn inputs_mut(&mut self) -> Vec<&mut Var> {
        op_inputs!(self, as_mut, inputs_mut)
    }
}

pub(crate) struct Node {
    /// None for parameters, whose value lives in the [`Param`].
    value: Option<Arc<Tensor>>,
    pub(crate) op: Op,
    /// Leaves only: keep the gradient for [`Tape::grad`].
    pub(crate) keep_grad: bool,
}

/// A borrowed value: a recorded tensor or a parameter's current value.
pub enum Value<'a> {
    Plain(&'a Tensor),
    Param(RwLockReadGuard<'a, ParamData>),
}

impl Deref for Value<'_> {
    type Target = Tensor;
    fn deref(&self) -> &Tensor {
        match self {
            Value::Plain(t) => t,
            Value::Param(p) => &p.value,
        }
    }
}

/// Records ops on one backend and differentiates them.
///
/// A branch of [`Tape::fork`] is a tape too: it reads the forking tape's nodes
/// (`parent`, the vars below `base`) and records its own from `base` on.
pub struct Tape<'p> {
    backend: Backend,
    /// This tape's nodes: var `v` is `nodes[v - base]` for `v ≥ base`.
    pub(crate) nodes: Vec<Node>,
    /// Gradients of leaves that asked for them, from the last backward pass.
    leaf_grads: Vec<(Var, Tensor)>,
    /// The pairs of independent node ranges [`Tape::fork`] recorded, in order.
    pub(crate) forks: Vec<fork::Region>,
    /// The first var of this tape's own (0, or a branch's start).
    base: usize,
    /// In a branch, the forking tape's nodes (the vars below `base`); else empty.
    parent: &'p [Node],
    /// Whether this tape is a branch of a fork.
    branch: bool,
}

impl Tape<'static> {
    /// An empty tape whose constants live on `backend`.
    pub fn new(backend: Backend) -> Self {
        Tape {
            backend,
            nodes: Vec::new(),
            leaf_grads: Vec::new(),
            forks: Vec::new(),
            base: 0,
            parent: &[],
            branch: false,
        }
    }
}

impl<'p> Tape<'p> {
    /// The node of `v`, in this tape or (in a branch) the forking one.
    fn node(&self, v: Var) -> &Node {
        if v.0 < self.base {
            &self.parent[v.0]
        } else {
            &self.nodes[v.0 - self.base]
        }
    }

    /// The var the next recorded node gets.
    fn next_var(&self) -> Var {
        Var(self.base + self.nodes.len())
    }

    /// The backend constants are created on.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// Number of recorded nodes (in a branch, the forking tape's included).
    pub fn len(&self) -> usize {
        self.base + self.nodes.len()
    }

    /// Whether nothing is recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn push(&mut self, value: Tensor, op: Op) -> Var {
        let v = self.next_var();
        self.nodes.push(Node { value: Some(Arc::new(value)), op, keep_grad: false });
        v
    }

    /// The value of `v`.
    pub fn value(&self, v: Var) -> Value<'_> {
        let n = self.node(v);
        match (&n.value, &n.op) {
            (Some(t), _) => Value::Plain(t),
            (None, Op::Param(p)) => Value::Param(p.borrow()),
            (None, _) => unreachable!("only parameters have no recorded value"),
        }
    }

    /// Consumes the tape, returning the value of `v` (without a copy when nothing else shares it).
    pub fn into_value(mut self, v: Var) -> Tensor {
        let own = v.0.checked_sub(self.base).and_then(|i| self.nodes[i].value.take());
        match own {
            Some(rc) => Arc::try_unwrap(rc).unwrap_or_else(|rc| (*rc).clone()),
            None => self.value(v).clone(),
        }
    }

    /// The single value of a one-element var (a loss), read back from the device.
    pub fn item(&self, v: Var) -> Result<f32> {
        self.value(v).item()
    }

    /// Records an input that needs no gradient.
    pub fn input(&mut self, t: Tensor) -> Var {
        self.push(t, Op::Leaf)
    }

    /// Records an input whose gradient [`Tape::grad`] returns after a backward pass.
    pub fn input_with_grad(&mut self, t: Tensor) -> Var {
        let v = self.push(t, Op::Leaf);
        self.nodes.last_mut().expect("just pushed").keep_grad = true;
        v
    }

    /// Records the use of a parameter; backward adds into its gradient.
    pub fn param(&mut self, p: &Param) -> Var {
        let v = self.next_var();
        self.nodes.push(Node { value: None, op: Op::Param(p.clone()), keep_grad: false });
        v
    }

    /// The same value with no gradient flowing back through it.
    pub fn detach(&mut self, v: Var) -> Var {
        let value = match &self.node(v).value {
            Some(t) => t.clone(),
            None => Arc::new(self.value(v).clone()),
        };
        let d = self.next_var();
        self.nodes.push(Node { value: Some(value), op: Op::Leaf, keep_grad: false });
        d
    }

    /// The gradient of a leaf recorded with [`Tape::input_with_grad`], after [`Tape::backward`].
    pub fn grad(&self, v: Var) -> Option<&Tensor> {
        self.leaf_grads.iter().find(|(x, _)| *x == v).map(|(_, t)| t)
    }

    /// conv2d; x: `[N, C_in, H, W]`, w: `[C_out, C_in, kh, kw]`, b: `[C_out]`.
    pub fn conv2d(&mut self, x: Var, w: Var, b: Option<Var>, p: Conv2d) -> Result<Var> {
        let y = ops::conv2d(&self.value(x), &self.value(w), b.map(|b| self.value(b)).as_deref(), &p)?;
        Ok(self.push(y, Op::Conv2d { x, w, b, p }))
    }

    /// conv_transpose2d; x: `[N, C_in, H, W]`, w: `[C_in, C_out, kh, kw]`, b: `[C_out]`.
    pub fn conv_transpose2d(&mut self, x: Var, w: Var, b: Option<Var>, p: ConvTranspose2d) -> Result<Var> {
        let y = ops::conv_transpose2d(&self.value(x), &self.value(w), b.map(|b| self.value(b)).as_deref(), &p)?;
        Ok(self.push(y, Op::ConvTranspose2d { x, w, b, p }))
    }

    /// Batch norm over x: `[N, C, H, W]`; training mode updates the running statistics in place.
    #[allow(clippy::too_many_arguments)]
    pub fn batch_norm2d(
        &mut self,
        x: Var,
        gamma: Var,
        beta: Var,
        running_mean: &mut Tensor,
        running_var: &mut Tensor,
        p: BatchNorm2d,
        mode: Mode,
    ) -> Result<Var> {
        let (y, saved) = ops::batch_norm2d(
            &self.value(x),
            &self.value(gamma),
            &self.value(beta),
            running_mean,
            running_var,
            &p,
            mode,
        )?;
        Ok(self.push(y, Op::BatchNorm2d { x, gamma, beta, saved, mode }))
    }

    /// Batch norm then leaky ReLU with `slope` ≥ 0 (0: ReLU) as one op
    /// ([`ops::batch_norm2d_act`]): the same values and gradients as [`Tape::batch_norm2d`]
    /// followed by [`Tape::leaky_relu`], with one tensor fewer kept and fewer passes.
    #[allow(clippy::too_many_arguments)]
    pub fn batch_norm2d_act(
        &mut self,
        x: Var,
        gamma: Var,
        beta: Var,
        running_mean: &mut Tensor,
        running_var: &mut Tensor,
        p: BatchNorm2d,
        mode: Mode,
        slope: f32,
    ) -> Result<Var> {
        let (y, saved) = ops::batch_norm2d_act(
            &self.value(x),
            &self.value(gamma),
            &self.value(beta),
            running_mean,
            running_var,
            &p,
            mode,
            slope,
        )?;
        Ok(self.push(y, Op::BatchNorm2dAct { x, gamma, beta, saved, mode, slope }))
    }

    /// Leaky ReLU with `slope` (0: ReLU).
    pub fn leaky_relu(&mut self, x: Var, slope: f32) -> Result<Var> {
        let y = ops::leaky_relu(&self.value(x), slope)?;
        Ok(self.push(y, Op::LeakyRelu { x, slope }))
    }

    /// ReLU.
    pub fn relu(&mut self, x: Var) -> Result<Var> {
        self.leaky_relu(x, 0.0)
    }

    /// tanh.
    pub fn tanh(&mut self, x: Var) -> Result<Var> {
        let y = ops::tanh(&self.value(x))?;
        Ok(self.push(y, Op::Tanh { x }))
    }

    /// The logistic sigmoid.
    pub fn sigmoid(&mut self, x: Var) -> Result<Var> {
        let y = ops::sigmoid(&self.value(x))?;
        Ok(self.push(y, Op::Sigmoid { x }))
    }

    /// `a + b` (same shapes).
    pub fn add(&mut self, a: Var, b: Var) -> Result<Var> {
        let y = ops::add(&self.value(a), &self.value(b))?;
        Ok(self.push(y, Op::Add { a, b }))
    }

    /// `alpha·x`.
    pub fn scale(&mut self, x: Var, alpha: f32) -> Result<Var> {
        let y = ops::scale(&self.value(x), alpha)?;
        Ok(self.push(y, Op::Scale { x, alpha }))
    }

    /// Fully connected: x `[N, in]`, w `[out, in]`, b `[out]` → `[N, out]`.
    pub fn linear(&mut self, x: Var, w: Var, b: Option<Var>) -> Result<Var> {
        let y = ops::linear(&self.value(x), &self.value(w), b.map(|b| self.value(b)).as_deref())?;
        Ok(self.push(y, Op::Linear { x, w, b }))
    }

    /// `mean((a − b)²)` → `[]`.
    pub fn mse(&mut self, a: Var, b: Var) -> Result<Var> {
        let y = ops::mse(&self.value(a), &self.value(b))?;
        Ok(self.push(y, Op::Mse { a, b }))
    }

    /// Mean binary cross-entropy of logits `x` against the constant target `target` → `[]`.
    pub fn bce_with_logits(&mut self, x: Var, target: f32) -> Result<Var> {
        let t = {
            let xv = self.value(x);
            Tensor::new(xv.shape(), vec![target; xv.numel()], xv.backend())?
        };
        let y = ops::bce_with_logits(&self.value(x), &t)?;
        Ok(self.push(y, Op::Bce { x, target: Arc::new(t) }))
    }

    /// `Σ x` → `[]`.
    pub fn sum(&mut self, x: Var) -> Result<Var> {
        let y = ops::sum(&self.value(x))?;
        Ok(self.push(y, Op::Sum { x, alpha: 1.0 }))
    }

    /// `mean(x)` → `[]`.
    pub fn mean(&mut self, x: Var) -> Result<Var> {
        let n = self.value(x).numel().max(1);
        let y = ops::mean(&self.value(x))?;
        Ok(self.push(y, Op::Sum { x, alpha: 1.0 / n as f32 }))
    }

    /// The same values under `shape` (as many elements).
    pub fn reshape(&mut self, x: Var, shape: &[usize]) -> Result<Var> {
        let y = self.value(x).clone().reshape(shape)?;
        Ok(self.push(y, Op::Reshape { x }))
    }

    /// `[N, …] → [N, ∏…]`.
    pub fn flatten(&mut self, x: Var) -> Result<Var> {
        let s = self.value(x).shape().to_vec();
        if s.is_empty() {
            return shape_err("flatten", "cannot flatten a scalar");
        }
        let rest = s[1..].iter().product();
        self.reshape(x, &[s[0], rest])
    }
}
