//! Saving and restoring a set of parameters, their optimizer state and other named
//! tensors (batch-norm running statistics) through [`checkpoint`].
//!
//! Names: parameters and buffers as given (`g_ab.enc1.conv.weight`); optimizer
//! state as `adam.<name>.m` / `adam.<name>.v`; the optimizer's step count in the
//! metadata `optimizer_steps`. [`first_non_finite`] and [`finite_flag`] check such tensors for
//! divergence.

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

/// The first non-finite value of `v` and its index: a vectorised pass over blocks (large
/// tensors' spans on several threads), the position only searched in the block that fails.
pub fn first_non_finite(v: &[f32]) -> Option<(usize, f32)> {
    use rayon::prelude::*;
    const BLOCK: usize = 256;
    const SPAN: usize = 1 << 16;
    let serial = |v: &[f32]| {
        v.chunks(BLOCK).enumerate().find(|(_, b)| !b.iter().fold(true, |ok, x| ok & x.is_finite())).map(|(i, b)| {
            let j = b.iter().position(|x| !x.is_finite()).expect("the block holds one");
            (i * BLOCK + j, b[j])
        })
    };
    if v.len() <= SPAN {
        return serial(v);
    }
    v.par_chunks(SPAN).enumerate().find_map_first(|(i, span)| serial(span).map(|(j, x)| (i * SPAN + j, x)))
}

/// One value on `t`'s backend that is 0 when every value of `t` is finite and NaN otherwise:
/// mean |t − t| (inf − inf and NaN − NaN are NaN, and a finite x − x is exactly 0, so a large
/// finite tensor cannot overflow it as a plain sum could). On the GPU it is two small
/// dispatches whose one value can be read back with others in one submission.
pub fn finite_flag(t: &Tensor) -> Result<Tensor> {
    crate::ops::l1(t, t)
}
