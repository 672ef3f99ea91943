//! Optimizers: Adam (bias-corrected, optional L2 weight decay, PyTorch semantics)
//! and plain SGD, on whichever backend the parameters live.

use crate::error::{Error, Result};
use crate::ops;
use crate::shape::AdamStep;
use crate::tape::Param;
use crate::tensor::Tensor;

/// The update rules by name: `adam` or `sgd`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerName {
    /// Adam with [`OptimizerKind::adam`]'s β and ε.
    Adam,
    /// Plain SGD.
    Sgd,
}

/// Which update rule, with its hyper-parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum OptimizerKind {
    Adam { lr: f32, beta1: f32, beta2: f32, eps: f32, weight_decay: f32 },
    Sgd { lr: f32, weight_decay: f32 },
}

impl OptimizerKind {
    /// The default rule, DCGAN's Adam: β 0.5/0.999, ε 1e-8, at `lr` (training's default is 2e-4).
    pub fn adam(lr: f32) -> Self {
        OptimizerKind::Adam { lr, beta1: 0.5, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }

    /// Plain `w ← w − lr·g`.
    pub fn sgd(lr: f32) -> Self {
        OptimizerKind::Sgd { lr, weight_decay: 0.0 }
    }

    /// `adam` or `sgd`.
    pub fn name(&self) -> &'static str {
        match self.rule() {
            OptimizerName::Adam => "adam",
            OptimizerName::Sgd => "sgd",
        }
    }

    /// The rule without its hyper-parameters.
    pub fn rule(&self) -> OptimizerName {
        match self {
            OptimizerKind::Adam { .. } => OptimizerName::Adam,
            OptimizerKind::Sgd { .. } => OptimizerName::Sgd,
        }
    }

    /// The learning rate.
    pub fn lr(&self) -> f32 {
        match self {
            OptimizerKind::Adam { lr, .. } | OptimizerKind::Sgd { lr, .. } => *lr,
        }
    }

    /// The L2 weight decay.
    pub fn weight_decay(&self) -> f32 {
        match self {
            OptimizerKind::Adam { weight_decay, .. } | OptimizerKind::Sgd { weight_decay, .. } => *weight_decay,
        }
    }

    /// The rule `name` (`adam` with [`OptimizerKind::adam`]'s β and ε, or `sgd`) at `lr`.
    pub fn new(name: OptimizerName, lr: f32, weight_decay: f32) -> Self {
        match name {
            OptimizerName::Adam => OptimizerKind::adam(lr).with_weight_decay(weight_decay),
            OptimizerName::Sgd => OptimizerKind::sgd(lr).with_weight_decay(weight_decay),
        }
    }

    /// The same rule at learning rate `lr`.
    pub fn with_lr(self, lr: f32) -> Self {
        match self {
            OptimizerKind::Adam { beta1, beta2, eps, weight_decay, .. } => {
                OptimizerKind::Adam { lr, beta1, beta2, eps, weight_decay }
            }
            OptimizerKind::Sgd { weight_decay, .. } => OptimizerKind::Sgd { lr, weight_decay },
        }
    }

    /// The same rule with an L2 penalty `wd·w` added to every gradient.
    pub fn with_weight_decay(self, wd: f32) -> Self {
        match self {
            OptimizerKind::Adam { lr, beta1, beta2, eps, .. } => {
                OptimizerKind::Adam { lr, beta1, beta2, eps, weight_decay: wd }
            }
            OptimizerKind::Sgd { lr, .. } => OptimizerKind::Sgd { lr, weight_decay: wd },
        }
    }
}

/// An optimizer over a fixed set of parameters; their state (Adam's `m`, `v`) lives in
/// the parameters themselves, the step count here.
pub struct Optimizer {
    pub kind: OptimizerKind,
    /// Steps taken so far (Adam's bias correction uses step + 1 for the next one).
    pub steps: u64,
    params: Vec<Param>,
}

impl Optimizer {
    pub fn new(kind: OptimizerKind, params: Vec<Param>) -> Self {
        Optimizer { kind, steps: 0, params }
    }

    /// The parameters it updates.
    pub fn params(&self) -> &[Param] {
        &self.params
    }

    /// Drops every parameter's gradient.
    pub fn zero_grad(&self) {
        self.params.iter().for_each(Param::zero_grad);
    }

    /// One update of every parameter that has a gradient; the gradients are left in place.
    pub fn step(&mut self) -> Result<()> {
        self.steps += 1;
        let t = self.steps as i32;
        for p in &self.params {
            let mut d = p.borrow_mut();
            let d = &mut *d;
            let Some(g) = d.grad.as_ref() else { continue };
            match self.kind {
                OptimizerKind::Sgd { lr, weight_decay } => ops::sgd_step(&mut d.value, g, lr, weight_decay)?,
                OptimizerKind::Adam { lr, beta1, beta2, eps, weight_decay } => {
                    for name in ["m", "v"] {
                        if !d.state.iter().any(|(n, _)| *n == name) {
                            d.state.push((name, Tensor::zeros(d.value.shape(), d.value.backend())?));
                        }
                    }
                    let s = AdamStep {
                        lr,
                        beta1,
                        beta2,
                        eps,
                        weight_decay,
                        bias1: 1.0 - beta1.powi(t),
                        bias2: 1.0 - beta2.powi(t),
                    };
                    let [(_, m), (_, v)] = &mut d.state[..] else {
                        return Err(Error::Invalid(format!("parameter {} has unexpected optimizer state", d.name)));
                    };
                    ops::adam_step(&mut d.value, g, m, v, &s)?;
                }
            }
        }
        Ok(())
    }
}
