//! Launchers for reduce.wgsl: per-channel sums (bias gradients) and split-K sums.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/reduce.wgsl");
pub const CHANNEL_SUM: Kernel = Kernel { file: "reduce.wgsl", source: SRC, entry: "channel_sum" };
pub const SUM_SPLITS: Kernel = Kernel { file: "reduce.wgsl", source: SRC, entry: "sum_splits" };

/// Mirrors `Params` in reduce.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    c: u32,
    plane: u32,
    len: u32,
    splits: u32,
    groups_x: u32,
    _pad: [u32; 2],
}

/// Per-channel sums of `x: [n, c, plane]` → `[c]`.
pub fn channel_sum(ctx: &GpuContext, x: &GpuBuffer, n: usize, c: usize, plane: usize) -> GpuBuffer {
    let out = ctx.alloc(c);
    let (gx, gy) = split_groups(c);
    let p = Params { n: n as u32, c: c as u32, plane: plane as u32, len: 0, splits: 0, groups_x: gx, _pad: [0; 2] };
    ctx.launch(&CHANNEL_SUM, &p, &[(1, x), (2, &out)], [gx, gy, 1]);
    out
}

/// `out[i] = Σ_s partial[s·len + i]` for `partial: [splits, len]` → `[len]`.
pub fn sum_splits(ctx: &GpuContext, partial: &GpuBuffer, splits: usize, len: usize) -> GpuBuffer {
    let out = ctx.alloc(len);
    let (gx, gy) = split_groups(len.div_ceil(256));
    let p = Params { n: 0, c: 0, plane: 0, len: len as u32, splits: splits as u32, groups_x: gx, _pad: [0; 2] };
    ctx.launch(&SUM_SPLITS, &p, &[(1, partial), (2, &out)], [gx, gy, 1]);
    out
}
