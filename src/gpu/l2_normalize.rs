//! Launchers for l2_normalize.wgsl: row-wise L2 normalisation of `[N, D]`, forward and
//! backward, one workgroup per row.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/l2_normalize.wgsl");
pub const FORWARD: Kernel = Kernel { file: "l2_normalize.wgsl", source: SRC, entry: "forward" };
pub const BACKWARD: Kernel = Kernel { file: "l2_normalize.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in l2_normalize.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    d: u32,
    eps: f32,
    groups_x: u32,
}

fn run(ctx: &GpuContext, k: &Kernel, x: &GpuBuffer, g: Option<&GpuBuffer>, n: usize, d: usize, eps: f32) -> GpuBuffer {
    let (gx, gy) = split_groups(n);
    let p = Params { n: n as u32, d: d as u32, eps, groups_x: gx };
    let out = ctx.alloc(n * d);
    match g {
        Some(g) => ctx.launch(k, &p, &[(1, x), (2, &out), (3, g)], [gx, gy, 1]),
        None => ctx.launch(k, &p, &[(1, x), (2, &out)], [gx, gy, 1]),
    }
    out
}

/// `y = x / max(‖x_row‖, eps)`; x: `[n, d]`.
pub fn forward(ctx: &GpuContext, x: &GpuBuffer, n: usize, d: usize, eps: f32) -> GpuBuffer {
    run(ctx, &FORWARD, x, None, n, d, eps)
}

/// Gradient of [`forward`] for upstream `g: [n, d]`.
pub fn backward(ctx: &GpuContext, x: &GpuBuffer, g: &GpuBuffer, n: usize, d: usize, eps: f32) -> GpuBuffer {
    run(ctx, &BACKWARD, x, Some(g), n, d, eps)
}
