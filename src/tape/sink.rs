//! Where the reverse walk sends gradients: the [`Sink`] a node's backward writes to and
//! the sum that folds a gradient into its slot. Both walks use it, the sequential one
//! (`backward.rs`) and the forked branches' (`fork.rs`), so it sits below both.

use super::{Param, Var};
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// Adds `g` into `slot` (a value used twice gets the sum of its gradients).
pub(super) fn accumulate(slot: &mut Option<Tensor>, g: Tensor) -> Result<()> {
    match slot {
        Some(acc) => ops::add_assign(acc, &g),
        None => {
            *slot = Some(g);
            Ok(())
        }
    }
}

/// Where a node's backward sends its gradients.
pub(super) trait Sink {
    /// The gradient of the input `v`.
    fn var(&mut self, v: Var, g: Tensor) -> Result<()>;
    /// The gradient of a parameter the node recorded.
    fn param(&mut self, p: &Param, g: Tensor) -> Result<()>;
    /// The gradient of a leaf that keeps it.
    fn leaf(&mut self, v: Var, g: Tensor);
}
