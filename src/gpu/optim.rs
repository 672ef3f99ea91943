//! Launchers for optim.wgsl: in-place Adam and SGD.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use crate::shape::AdamStep;
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/optim.wgsl");
pub const ADAM: Kernel = Kernel { file: "optim.wgsl", source: SRC, entry: "adam" };
pub const SGD: Kernel = Kernel { file: "optim.wgsl", source: SRC, entry: "sgd" };

/// Mirrors `Params` in optim.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    groups_x: u32,
    _p0: [u32; 2],
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    weight_decay: f32,
    bias1: f32,
    bias2: f32,
    _p1: f32,
}

fn params(len: usize, s: &AdamStep) -> (Params, [u32; 3]) {
    let (gx, gy) = split_groups(len.div_ceil(256));
    let p = Params {
        len: len as u32,
        groups_x: gx,
        _p0: [0; 2],
        lr: s.lr,
        beta1: s.beta1,
        beta2: s.beta2,
        eps: s.eps,
        weight_decay: s.weight_decay,
        bias1: s.bias1,
        bias2: s.bias2,
        _p1: 0.0,
    };
    (p, [gx, gy, 1])
}

/// One Adam step on `w` with gradient `g` and moments `m`, `v` (all updated in place but `g`).
pub fn adam(ctx: &GpuContext, w: &GpuBuffer, g: &GpuBuffer, m: &GpuBuffer, v: &GpuBuffer, s: &AdamStep) {
    let (p, groups) = params(w.len(), s);
    ctx.launch(&ADAM, &p, &[(1, w), (2, g), (3, m), (4, v)], groups);
}

/// `w −= lr·(g + wd·w)` in place.
pub fn sgd(ctx: &GpuContext, w: &GpuBuffer, g: &GpuBuffer, lr: f32, weight_decay: f32) {
    let s = AdamStep { lr, beta1: 0.0, beta2: 0.0, eps: 0.0, weight_decay, bias1: 1.0, bias2: 1.0 };
    let (p, groups) = params(w.len(), &s);
    ctx.launch(&SGD, &p, &[(1, w), (2, g)], groups);
}
