//! Launchers for elementwise.wgsl.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/elementwise.wgsl");
const fn k(entry: &'static str) -> Kernel {
    Kernel { file: "elementwise.wgsl", source: SRC, entry }
}
pub const UNARY: Kernel = k("unary");
pub const UNARY_BACKWARD: Kernel = k("unary_backward");
pub const ADD: Kernel = k("add");
pub const ADD_ASSIGN: Kernel = k("add_assign");
pub const BROADCAST: Kernel = k("broadcast");

/// Mirrors `Params` in elementwise.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    groups_x: u32,
    op: u32,
    _pad: u32,
    alpha: f32,
    _p: [f32; 3],
}

/// The unary functions of `unary` / `unary_backward`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unary {
    Tanh = 0,
    Sigmoid = 1,
}

fn run(ctx: &GpuContext, k: &Kernel, len: usize, op: u32, alpha: f32, bindings: &[(u32, &GpuBuffer)]) {
    let (gx, gy) = split_groups(len.div_ceil(256));
    let p = Params { len: len as u32, groups_x: gx, op, _pad: 0, alpha, _p: [0.0; 3] };
    ctx.launch(k, &p, bindings, [gx, gy, 1]);
}

/// `f(x)` elementwise.
pub fn unary(ctx: &GpuContext, f: Unary, x: &GpuBuffer) -> GpuBuffer {
    let y = ctx.alloc(x.len());
    run(ctx, &UNARY, x.len(), f as u32, 0.0, &[(1, x), (3, &y)]);
    y
}

/// `alpha·x` elementwise.
pub fn scale(ctx: &GpuContext, x: &GpuBuffer, alpha: f32) -> GpuBuffer {
    let y = ctx.alloc(x.len());
    run(ctx, &UNARY, x.len(), 2, alpha, &[(1, x), (3, &y)]);
    y
}

/// Gradient of `f` from its output `y` and upstream `dy`.
pub fn unary_backward(ctx: &GpuContext, f: Unary, y: &GpuBuffer, dy: &GpuBuffer) -> GpuBuffer {
    let dx = ctx.alloc(y.len());
    run(ctx, &UNARY_BACKWARD, y.len(), f as u32, 0.0, &[(1, y), (2, dy), (3, &dx)]);
    dx
}

/// `a + alpha·b`.
pub fn add(ctx: &GpuContext, a: &GpuBuffer, b: &GpuBuffer, alpha: f32) -> GpuBuffer {
    let y = ctx.alloc(a.len());
    run(ctx, &ADD, a.len(), 0, alpha, &[(1, a), (2, b), (3, &y)]);
    y
}

/// `acc += x`, in place.
pub fn add_assign(ctx: &GpuContext, acc: &GpuBuffer, x: &GpuBuffer) {
    run(ctx, &ADD_ASSIGN, acc.len(), 0, 0.0, &[(1, x), (3, acc)]);
}

/// `len` copies of `alpha·s[0]`.
pub fn broadcast(ctx: &GpuContext, s: &GpuBuffer, alpha: f32, len: usize) -> GpuBuffer {
    let y = ctx.alloc(len);
    run(ctx, &BROADCAST, len, 0, alpha, &[(1, s), (3, &y)]);
    y
}
