//! Launchers for leaky_relu.wgsl.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/leaky_relu.wgsl");
pub const FORWARD: Kernel = Kernel { file: "leaky_relu.wgsl", source: SRC, entry: "forward" };
pub const BACKWARD: Kernel = Kernel { file: "leaky_relu.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in leaky_relu.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    groups_x: u32,
    slope: f32,
    _pad: u32,
}

fn run(ctx: &GpuContext, k: &Kernel, x: &GpuBuffer, dy: Option<&GpuBuffer>, slope: f32) -> GpuBuffer {
    let y = ctx.alloc(x.len());
    let (gx, gy) = split_groups(x.len().div_ceil(256));
    let p = Params { len: x.len() as u32, groups_x: gx, slope, _pad: 0 };
    match dy {
        Some(dy) => ctx.launch(k, &p, &[(1, x), (2, &y), (3, dy)], [gx, gy, 1]),
        None => ctx.launch(k, &p, &[(1, x), (2, &y)], [gx, gy, 1]),
    }
    y
}

/// `y = x > 0 ? x : slope·x` over any shape.
pub fn forward(ctx: &GpuContext, x: &GpuBuffer, slope: f32) -> GpuBuffer {
    run(ctx, &FORWARD, x, None, slope)
}

/// `dx = x > 0 ? dy : slope·dy`.
pub fn backward(ctx: &GpuContext, x: &GpuBuffer, dy: &GpuBuffer, slope: f32) -> GpuBuffer {
    run(ctx, &BACKWARD, x, Some(dy), slope)
}
