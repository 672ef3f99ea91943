//! Launchers for batch_norm2d.wgsl.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use crate::shape::{BatchNorm2d, BnGeom, Mode};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/batch_norm2d.wgsl");
pub const STATS: Kernel = Kernel { file: "batch_norm2d.wgsl", source: SRC, entry: "stats" };
pub const APPLY: Kernel = Kernel { file: "batch_norm2d.wgsl", source: SRC, entry: "apply" };
pub const BACKWARD_REDUCE: Kernel = Kernel { file: "batch_norm2d.wgsl", source: SRC, entry: "backward_reduce" };
pub const BACKWARD_DATA: Kernel = Kernel { file: "batch_norm2d.wgsl", source: SRC, entry: "backward_data" };

/// Mirrors `Params` in batch_norm2d.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    c: u32,
    hw: u32,
    train: u32,
    eps: f32,
    momentum: f32,
    groups_x: u32,
    _pad: u32,
}

fn params(g: &BnGeom, mode: Mode, eps: f32, momentum: f32, groups_x: u32) -> Params {
    Params {
        n: g.n as u32,
        c: g.c as u32,
        hw: g.hw as u32,
        train: (mode == Mode::Train) as u32,
        eps,
        momentum,
        groups_x,
        _pad: 0,
    }
}

/// Per-channel `(mean, invstd)` as `[2·c]`; training mode also updates `running_*` in place.
pub fn stats(
    ctx: &GpuContext,
    g: &BnGeom,
    x: &GpuBuffer,
    running_mean: &GpuBuffer,
    running_var: &GpuBuffer,
    p: &BatchNorm2d,
    mode: Mode,
) -> GpuBuffer {
    let saved = ctx.alloc(2 * g.c);
    let (gx, gy) = split_groups(g.c);
    let p = params(g, mode, p.eps, p.momentum, gx);
    ctx.launch(&STATS, &p, &[(1, x), (2, running_mean), (3, running_var), (4, &saved)], [gx, gy, 1]);
    saved
}

fn elementwise_groups(g: &BnGeom) -> (u32, u32) {
    split_groups((g.n * g.c * g.hw).div_ceil(256))
}

/// `y = (x − mean)·invstd·γ + β`.
pub fn apply(
    ctx: &GpuContext,
    g: &BnGeom,
    x: &GpuBuffer,
    saved: &GpuBuffer,
    gamma: &GpuBuffer,
    beta: &GpuBuffer,
) -> GpuBuffer {
    let y = ctx.alloc(x.len());
    let (gx, gy) = elementwise_groups(g);
    let p = params(g, Mode::Eval, 0.0, 0.0, gx);
    ctx.launch(&APPLY, &p, &[(1, x), (5, saved), (6, gamma), (7, beta), (8, &y)], [gx, gy, 1]);
    y
}

/// Gradients `(dx, dγ, dβ)` given upstream `dy` and the `saved` statistics.
pub fn backward(
    ctx: &GpuContext,
    g: &BnGeom,
    x: &GpuBuffer,
    dy: &GpuBuffer,
    saved: &GpuBuffer,
    gamma: &GpuBuffer,
    mode: Mode,
) -> (GpuBuffer, GpuBuffer, GpuBuffer) {
    let (dgamma, dbeta) = (ctx.alloc(g.c), ctx.alloc(g.c));
    let (gx, gy) = split_groups(g.c);
    let p = params(g, mode, 0.0, 0.0, gx);
    ctx.launch(&BACKWARD_REDUCE, &p, &[(1, x), (9, dy), (5, saved), (10, &dgamma), (11, &dbeta)], [gx, gy, 1]);
    let dx = ctx.alloc(x.len());
    let (gx, gy) = elementwise_groups(g);
    let p = params(g, mode, 0.0, 0.0, gx);
    ctx.launch(
        &BACKWARD_DATA,
        &p,
        &[(1, x), (9, dy), (5, saved), (6, gamma), (12, &dgamma), (13, &dbeta), (8, &dx)],
        [gx, gy, 1],
    );
    (dx, dgamma, dbeta)
}
