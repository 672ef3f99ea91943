//! Launchers for loss.wgsl: reductions to a scalar and loss gradients.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/loss.wgsl");
pub const PARTIAL_SUMS: Kernel = Kernel { file: "loss.wgsl", source: SRC, entry: "partial_sums" };
pub const FINAL_SUM: Kernel = Kernel { file: "loss.wgsl", source: SRC, entry: "final_sum" };
pub const BACKWARD: Kernel = Kernel { file: "loss.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in loss.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    chunk: u32,
    op: u32,
    parts: u32,
    scale: f32,
    groups_x: u32,
    _p: [u32; 2],
}

/// What is summed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduce {
    /// `Σ a`.
    Sum = 0,
    /// `Σ (a − b)²`.
    SquaredError = 1,
    /// `Σ bce(a, b)`, logits a, targets b.
    Bce = 2,
    /// `Σ |a − b|`.
    AbsError = 3,
}

/// Values per workgroup in the first pass; fixed so the summation order is too.
const CHUNK: usize = 4096;

/// `scale·Σ term(a, b)` → a `[1]` buffer. `b` is ignored for [`Reduce::Sum`].
pub fn reduce(ctx: &GpuContext, op: Reduce, a: &GpuBuffer, b: Option<&GpuBuffer>, scale: f32) -> GpuBuffer {
    let parts = a.len().div_ceil(CHUNK).max(1);
    let partial = ctx.alloc(parts);
    let (gx, gy) = split_groups(parts);
    let p = Params {
        len: a.len() as u32,
        chunk: CHUNK as u32,
        op: op as u32,
        parts: parts as u32,
        scale,
        groups_x: gx,
        _p: [0; 2],
    };
    let b = b.unwrap_or(a);
    ctx.launch(&PARTIAL_SUMS, &p, &[(1, a), (2, b), (3, &partial)], [gx, gy, 1]);
    let out = ctx.alloc(1);
    ctx.launch(&FINAL_SUM, &p, &[(4, &partial), (5, &out)], [1, 1, 1]);
    out
}

/// Gradient with respect to `a` of `scale·Σ term(a, b)`, times the upstream scalar `g: [1]`.
pub fn backward(ctx: &GpuContext, op: Reduce, a: &GpuBuffer, b: &GpuBuffer, g: &GpuBuffer, scale: f32) -> GpuBuffer {
    assert!(op != Reduce::Sum, "the gradient of a sum is a broadcast");
    let dx = ctx.alloc(a.len());
    let (gx, gy) = split_groups(a.len().div_ceil(256));
    let p = Params { len: a.len() as u32, chunk: 0, op: op as u32, parts: 0, scale, groups_x: gx, _p: [0; 2] };
    ctx.launch(&BACKWARD, &p, &[(1, a), (2, b), (6, g), (5, &dx)], [gx, gy, 1]);
    dx
}
