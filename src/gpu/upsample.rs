//! Launchers for upsample.wgsl: nearest-neighbour 2× upsampling and its gradient.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/upsample.wgsl");
pub const NEAREST2X: Kernel = Kernel { file: "upsample.wgsl", source: SRC, entry: "nearest2x" };
pub const NEAREST2X_BACKWARD: Kernel = Kernel { file: "upsample.wgsl", source: SRC, entry: "nearest2x_backward" };

/// Mirrors `Params` in upsample.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    h: u32,
    w: u32,
    len: u32,
    groups_x: u32,
}

fn run(ctx: &GpuContext, k: &Kernel, x: &GpuBuffer, out_len: usize, h: usize, w: usize) -> GpuBuffer {
    let y = ctx.alloc(out_len);
    let (gx, gy) = split_groups(out_len.div_ceil(256));
    let p = Params { h: h as u32, w: w as u32, len: out_len as u32, groups_x: gx };
    ctx.launch(k, &p, &[(1, x), (2, &y)], [gx, gy, 1]);
    y
}

/// `[N, C, h, w] → [N, C, 2h, 2w]`, each value repeated over a 2×2 block.
pub fn nearest2x(ctx: &GpuContext, x: &GpuBuffer, h: usize, w: usize) -> GpuBuffer {
    run(ctx, &NEAREST2X, x, 4 * x.len(), h, w)
}

/// Gradient of [`nearest2x`]: `g: [N, C, 2h, 2w] → [N, C, h, w]`, the sum of each 2×2 block.
pub fn nearest2x_backward(ctx: &GpuContext, g: &GpuBuffer, h: usize, w: usize) -> GpuBuffer {
    run(ctx, &NEAREST2X_BACKWARD, g, g.len() / 4, h, w)
}
