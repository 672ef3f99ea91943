//! The dispatch layer: one function per op, run on the backend the tensors live on.
//!
//! Shapes are checked here once (through `shape.rs`), before either backend runs;
//! an op on tensors from two backends is an error.

mod activation;
mod augment;
mod batch_norm;
mod contrastive;
mod conv;
mod linear;
mod loss;
mod optim;
mod patch_norm;
mod upsample;

pub use activation::*;
pub use augment::*;
pub use batch_norm::*;
pub use contrastive::*;
pub use conv::*;
pub use linear::*;
pub use loss::*;
pub use optim::*;
pub use patch_norm::*;
pub use upsample::*;

use crate::error::{shape_err, Result};
use crate::gpu::GpuBuffer;
use crate::tensor::{common_backend, Backend, Tensor};

/// Borrowed storage of several tensors known to share one backend.
pub(crate) enum Views<'a> {
    Cpu(Vec<&'a [f32]>),
    Gpu(Vec<&'a GpuBuffer>),
}

pub(crate) fn views<'a>(op: &'static str, ts: &[(&str, &'a Tensor)]) -> Result<Views<'a>> {
    Ok(match common_backend(op, ts)? {
        Backend::Cpu => Views::Cpu(ts.iter().map(|t| t.1.cpu_data().expect("cpu")).collect()),
        Backend::Gpu => Views::Gpu(ts.iter().map(|t| t.1.gpu_buffer().expect("gpu")).collect()),
    })
}

pub(crate) fn with_opt<'a>(
    mut v: Vec<(&'static str, &'a Tensor)>,
    name: &'static str,
    t: Option<&'a Tensor>,
) -> Vec<(&'static str, &'a Tensor)> {
    if let Some(t) = t {
        v.push((name, t));
    }
    v
}

pub(crate) fn expect_shape(op: &'static str, name: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.shape() != want {
        return shape_err(op, format!("{name} must have shape {want:?}, got {:?}", t.shape()));
    }
    Ok(())
}
