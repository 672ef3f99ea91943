//! Optimizer updates in place on either backend.

use super::expect_shape;
use crate::cpu;
use crate::error::Result;
use crate::gpu;
use crate::shape::AdamStep;
use crate::tensor::{common_backend, Storage, Tensor};

/// One Adam step on `w` (in place) with gradient `g` and moments `m`, `v` (in place).
pub fn adam_step(w: &mut Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, s: &AdamStep) -> Result<()> {
    const OP: &str = "adam";
    for (name, t) in [("grad", g), ("m", &*m), ("v", &*v)] {
        expect_shape(OP, name, t, w.shape())?;
    }
    common_backend(OP, &[("weight", w), ("grad", g), ("m", m), ("v", v)])?;
    let _p = crate::profile::scope("adam", g.backend());
    match (w.storage_mut(), g.storage(), m.storage_mut(), v.storage_mut()) {
        (Storage::Cpu(w), Storage::Cpu(g), Storage::Cpu(m), Storage::Cpu(v)) => cpu::optim::adam(w, g, m, v, s),
        (Storage::Gpu(w), Storage::Gpu(g), Storage::Gpu(m), Storage::Gpu(v)) => {
            gpu::optim::adam(gpu::context()?, w, g, m, v, s)
        }
        _ => unreachable!("checked by common_backend"),
    }
    Ok(())
}

/// `w −= lr·(g + weight_decay·w)` in place.
pub fn sgd_step(w: &mut Tensor, g: &Tensor, lr: f32, weight_decay: f32) -> Result<()> {
    const OP: &str = "sgd";
    expect_shape(OP, "grad", g, w.shape())?;
    common_backend(OP, &[("weight", w), ("grad", g)])?;
    let _p = crate::profile::scope("sgd", g.backend());
    match (w.storage_mut(), g.storage()) {
        (Storage::Cpu(w), Storage::Cpu(g)) => cpu::optim::sgd(w, g, lr, weight_decay),
        (Storage::Gpu(w), Storage::Gpu(g)) => gpu::optim::sgd(gpu::context()?, w, g, lr, weight_decay),
        _ => unreachable!("checked by common_backend"),
    }
    Ok(())
}
