//! Saving and restoring a set of parameters, their optimizer state and other named
//! tensors (batch-norm running statistics) through [`checkpoint`].
//!
//! Names: parameters and buffers as given (`g_ab.enc1.conv.weight`); optimizer
//! state as `adam.<name>.m` / `adam.<name>.v`; the optimizer's step count in the
//! metadata `optimizer_steps`.

use super::checkpoint::{self, Checkpoint};
use super::optim::Optimizer;
use crate::error::{Error, Result};
use crate::tape::Param;
use crate::tensor::{Backend, Tensor};
use std::path::Path;

/// Prefix of optimizer-state tensors.
pub const OPTIMIZER_PREFIX: &str = "adam.";

/// Writes parameters, optimizer state and `buffers` (name, tensor) atomically.
pub fn save(
    path: &Path,
    params: &[Param],
    buffers: &[(String, &Tensor)],
    optimizer: Option<&Optimizer>,
    config: &serde_json::Value,
    step: u64,
) -> Result<()> {
    let mut out: Vec<(String, Vec<usize>, Vec<f32>)> = Vec::new();
    for p in params {
        let d = p.borrow();
        out.push((d.name.clone(), d.value.shape().to_vec(), d.value.to_vec()?));
        if optimizer.is_some() {
            for (k, t) in &d.state {
                out.push((format!("{OPTIMIZER_PREFIX}{}.{k}", d.name), t.shape().to_vec(), t.to_vec()?));
            }
        }
    }
    for (name, t) in buffers {
        out.push((name.clone(), t.shape().to_vec(), t.to_vec()?));
    }
    let extra = optimizer.map(|o| vec![("optimizer_steps".to_string(), o.steps.to_string())]).unwrap_or_default();
    checkpoint::save(path, &out, config, step, &extra)
}

/// Loads every parameter's value (checking names and shapes) onto `backend`, and,
/// when `optimizer` is given and the checkpoint has its state, the optimizer state.
pub fn restore(ckpt: &Checkpoint, params: &[Param], optimizer: Option<&mut Optimizer>, backend: Backend) -> Result<()> {
    for p in params {
        let (name, shape) = (p.name(), p.shape());
        p.borrow_mut().value = Tensor::new(&shape, ckpt.get(&name, &shape)?.to_vec(), backend)?;
    }
    let Some(opt) = optimizer else { return Ok(()) };
    if !ckpt.tensors.keys().any(|k| k.starts_with(OPTIMIZER_PREFIX)) {
        return Ok(()); // valid: the optimizer starts fresh
    }
    for p in params {
        let (name, shape) = (p.name(), p.shape());
        let mut state = Vec::new();
        for k in ["m", "v"] {
            let key = format!("{OPTIMIZER_PREFIX}{name}.{k}");
            if ckpt.has(&key) {
                state.push((k, Tensor::new(&shape, ckpt.get(&key, &shape)?.to_vec(), backend)?));
            }
        }
        if !state.is_empty() && state.len() != 2 {
            return Err(Error::File {
                path: ckpt.path.display().to_string(),
                msg: format!("optimizer state of `{name}` is incomplete (needs both .m and .v)"),
            });
        }
        p.borrow_mut().state = state;
    }
    opt.steps = match ckpt.metadata.get("optimizer_steps") {
        Some(s) => s.parse().map_err(|_| Error::File {
            path: ckpt.path.display().to_string(),
            msg: format!("metadata `optimizer_steps` = {s:?} is not a number"),
        })?,
        None => ckpt.step,
    };
    Ok(())
}

/// Loads a named buffer (e.g. a running mean) of `shape` onto `backend`.
pub fn restore_buffer(ckpt: &Checkpoint, name: &str, shape: &[usize], backend: Backend) -> Result<Tensor> {
    Tensor::new(shape, ckpt.get(name, shape)?.to_vec(), backend)
}
