//! Trainable parameters: a value, its accumulated gradient and optimizer state,
//! shared between the layer that owns it and the tape that records its use.

use crate::tensor::Tensor;
use std::cell::{Ref, RefCell, RefMut};
use std::rc::Rc;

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
pub struct Param(Rc<RefCell<ParamData>>);

impl Param {
    /// A parameter named `name` with initial value `value` and no gradient.
    pub fn new(name: impl Into<String>, value: Tensor) -> Self {
        Param(Rc::new(RefCell::new(ParamData { name: name.into(), value, grad: None, state: Vec::new() })))
    }

    /// Read access.
    pub fn borrow(&self) -> Ref<'_, ParamData> {
        self.0.borrow()
    }

    /// Write access (optimizers, checkpoint loading).
    pub fn borrow_mut(&self) -> RefMut<'_, ParamData> {
        self.0.borrow_mut()
    }

    /// The checkpoint name.
    pub fn name(&self) -> String {
        self.0.borrow().name.clone()
    }

    /// The shape of the value.
    pub fn shape(&self) -> Vec<usize> {
        self.0.borrow().value.shape().to_vec()
    }

    /// Drops the accumulated gradient.
    pub fn zero_grad(&self) {
        self.0.borrow_mut().grad = None;
    }

    /// Whether two handles share one parameter.
    pub fn same(&self, other: &Param) -> bool {
        Rc::ptr_eq(&self.0, &other.0)
    }
}
