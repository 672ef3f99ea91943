//! Launchers for patch_norm.wgsl: per-cell normalisation of `[N, C, H, W]` planes.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/patch_norm.wgsl");
pub const FORWARD: Kernel = Kernel { file: "patch_norm.wgsl", source: SRC, entry: "forward" };
pub const BACKWARD: Kernel = Kernel { file: "patch_norm.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in patch_norm.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    cells: u32,
    h: u32,
    w: u32,
    side: u32,
    cells_x: u32,
    per_plane: u32,
    eps: f32,
    groups_x: u32,
}

fn run(
    ctx: &GpuContext,
    k: &Kernel,
    x: &GpuBuffer,
    g: Option<&GpuBuffer>,
    hw: (usize, usize),
    patch: usize,
    eps: f32,
) -> GpuBuffer {
    let (h, w) = hw;
    let per_plane = h.div_ceil(patch) * w.div_ceil(patch);
    let cells = x.len() / (h * w) * per_plane;
    let (gx, gy) = split_groups(cells.div_ceil(64));
    let p = Params {
        cells: cells as u32,
        h: h as u32,
        w: w as u32,
        side: patch as u32,
        cells_x: w.div_ceil(patch) as u32,
        per_plane: per_plane as u32,
        eps,
        groups_x: gx,
    };
    let y = ctx.alloc(x.len());
    match g {
        Some(g) => ctx.launch(k, &p, &[(1, x), (2, &y), (3, g)], [gx, gy, 1]),
        None => ctx.launch(k, &p, &[(1, x), (2, &y)], [gx, gy, 1]),
    }
    y
}

/// `y = (x − μ)/sqrt(σ² + eps)` per `patch × patch` cell of each `h × w` plane.
pub fn forward(ctx: &GpuContext, x: &GpuBuffer, h: usize, w: usize, patch: usize, eps: f32) -> GpuBuffer {
    run(ctx, &FORWARD, x, None, (h, w), patch, eps)
}

/// Gradient of [`forward`] for upstream `g` (same shape as x).
pub fn backward(
    ctx: &GpuContext,
    x: &GpuBuffer,
    g: &GpuBuffer,
    h: usize,
    w: usize,
    patch: usize,
    eps: f32,
) -> GpuBuffer {
    run(ctx, &BACKWARD, x, Some(g), (h, w), patch, eps)
}
