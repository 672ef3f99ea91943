//! Launchers for cross_entropy.wgsl: row-wise softmax cross-entropy of logits `[N, M]`,
//! forward (the rows' losses, then their mean by loss.wgsl's deterministic reduction) and
//! backward, one workgroup per row.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use super::loss::{reduce, Reduce};
use crate::cpu::cross_entropy::CeGeom;
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/cross_entropy.wgsl");
pub const FORWARD: Kernel = Kernel { file: "cross_entropy.wgsl", source: SRC, entry: "forward" };
pub const BACKWARD: Kernel = Kernel { file: "cross_entropy.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in cross_entropy.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    m: u32,
    exclude_self: u32,
    groups_x: u32,
    scale: f32,
    mask: u32,
    _p: [u32; 2],
}

/// The parameters and, on the device, the positives' row offsets `[n + 1]` and columns (as
/// f32: `CeGeom` keeps both below 2^24, where f32 is exact) and the keep mask `[n, m]` of the
/// excluded sets (one unread cell without sets).
fn setup(ctx: &GpuContext, g: &CeGeom) -> (Params, [GpuBuffer; 3], [u32; 3]) {
    let (gx, gy) = split_groups(g.n);
    let keep = g.keep_mask();
    let p = Params {
        n: g.n as u32,
        m: g.m as u32,
        exclude_self: g.exclude_self as u32,
        groups_x: gx,
        scale: 1.0 / g.counted as f32,
        mask: keep.is_some() as u32,
        _p: [0; 2],
    };
    let f = |v: &[usize]| v.iter().map(|&i| i as f32).collect::<Vec<f32>>();
    let keep = ctx.upload(&keep.unwrap_or_else(|| vec![1.0]));
    (p, [ctx.upload(&f(&g.offsets)), ctx.upload(&f(&g.cols)), keep], [gx, gy, 1])
}

/// The mean over rows with positives of their softmax cross-entropy → a `[1]` buffer;
/// logits: `[n, m]`.
pub fn forward(ctx: &GpuContext, logits: &GpuBuffer, g: &CeGeom) -> GpuBuffer {
    let (p, [off, cols, keep], groups) = setup(ctx, g);
    let rows = ctx.alloc(g.n);
    ctx.launch(&FORWARD, &p, &[(1, logits), (2, &off), (3, &cols), (4, &rows), (6, &keep)], groups);
    reduce(ctx, Reduce::Sum, &rows, None, p.scale)
}

/// Gradient of [`forward`] with respect to the logits times the upstream scalar `up: [1]` → `[n, m]`.
pub fn backward(ctx: &GpuContext, logits: &GpuBuffer, g: &CeGeom, up: &GpuBuffer) -> GpuBuffer {
    let (p, [off, cols, keep], groups) = setup(ctx, g);
    let dx = ctx.alloc(g.n * g.m);
    ctx.launch(&BACKWARD, &p, &[(1, logits), (2, &off), (3, &cols), (4, &dx), (5, up), (6, &keep)], groups);
    dx
}
