//! Trainable parameters: a value, its accumulated gradient and optimizer state,
//! shared between the layer that owns it and the tape that records its use.
//!
//! A handle can cross threads ([`crate::tape::Tape::fork`] records two nets at once), so
//! it is an `Arc<RwLock>`; the tape never lets two threads touch one parameter's gradient.

use crate::tensor::Tensor;
use std::sync::{Arc, RwLock, RwLockReadGuard, RwLockWriteGuard};

/// What a parameter holds.
#[derive(Debug)]
pub struct ParamData {
    /// Checkpoint name, e.g. `g_ab.enc1.conv.weight`.
    pub name: String,
    pub value: Tensor,
    /// Sum of the gradients of every backward pass since the last [`Param::zero_grad`].
    pub grad: Option<Tensor>,
    /// Optimizer state by name (Adam: `m`, `v`), created by the optimizer on first use.
    pub state: Vec<(&'static str, Tensor)>,
}

/// A shared handle to a parameter (cloning shares it).
#[derive(Clone, Debug)]
pub struct Param(Arc<RwLock<ParamData>>);

impl Param {
    /// A parameter named `name` with initial value `value` and no gradient.
    pub fn new(name: impl Into<String>, value: Tensor) -> Self {
        Param(Arc::new(RwLock::new(ParamData { name: name.into(), value, grad: None, state: Vec::new() })))
    }

    /// Read access.
    pub fn borrow(&self) -> RwLockReadGuard<'_, ParamData> {
        // a panic while a guard is held poisons the lock; the data is still whole
        self.0.read().unwrap_or_else(|e| e.into_inner())
    }

    /// Write access (optimizers, checkpoint loading).
    pub fn borrow_mut(&self) -> RwLockWriteGuard<'_, ParamData> {
        self.0.write().unwrap_or_else(|e| e.into_inner())
    }

    /// The checkpoint name.
    pub fn name(&self) -> String {
        self.borrow().name.clone()
    }

    /// The shape of the value.
    pub fn shape(&self) -> Vec<usize> {
        self.borrow().value.shape().to_vec()
    }

    /// Drops the accumulated gradient.
    pub fn zero_grad(&self) {
        self.borrow_mut().grad = None;
    }

    /// Whether two handles share one parameter.
    pub fn same(&self, other: &Param) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}
