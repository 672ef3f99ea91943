//! Launchers for conv2d.wgsl (forward, backward-filter) and conv_transpose2d.wgsl
//! (the stride-skipping gather), in terms of [`ConvGeom`]'s three primitives.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use super::reduce;
use crate::shape::ConvGeom;
use bytemuck::{Pod, Zeroable};

const CONV: &str = include_str!("../../shaders/conv2d.wgsl");
const GATHER: &str = include_str!("../../shaders/conv_transpose2d.wgsl");

pub const FORWARD: Kernel = Kernel { file: "conv2d.wgsl", source: CONV, entry: "forward" };
pub const BACKWARD_FILTER: Kernel = Kernel { file: "conv2d.wgsl", source: CONV, entry: "backward_filter" };
pub const GATHER_KERNEL: Kernel = Kernel { file: "conv_transpose2d.wgsl", source: GATHER, entry: "gather" };

/// Mirrors `Params` in conv2d.wgsl and conv_transpose2d.wgsl (the last four
/// words are kernel-specific).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    geom: [u32; 12],
    extra: [u32; 4],
}

fn params(g: &ConvGeom, has_bias: bool, extra: [u32; 4]) -> Params {
    let u = |v: usize| v as u32;
    Params {
        geom: [
            u(g.n),
            u(g.c_in),
            u(g.h),
            u(g.w),
            u(g.c_out),
            u(g.kh),
            u(g.kw),
            u(g.stride),
            u(g.padding),
            u(g.ho),
            u(g.wo),
            has_bias as u32,
        ],
        extra,
    }
}

/// Threads per workgroup along x and y in all three conv kernels; each thread owns 4×4 outputs.
const WG: (usize, usize) = (16, 4);

/// Forward: image `[n, c_in, h, w]`, weight `[c_out, c_in, kh, kw]`, bias `[c_out]` → `[n, c_out, ho, wo]`.
pub fn forward(
    ctx: &GpuContext,
    g: &ConvGeom,
    image: &GpuBuffer,
    weight: &GpuBuffer,
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    let out = ctx.alloc(g.n * g.c_out * g.ho * g.wo);
    let tiles = (g.n * g.ho * g.wo).div_ceil(4);
    let (gx, gz) = split_groups(tiles.div_ceil(WG.0));
    let gy = g.c_out.div_ceil(4).div_ceil(WG.1) as u32;
    let p = params(g, bias.is_some(), [0, 0, gx, 0]);
    let b = bias.unwrap_or(weight);
    ctx.launch(&FORWARD, &p, &[(1, image), (2, weight), (3, b), (4, &out)], [gx, gy, gz]);
    out
}

/// Backward-data (transposed-convolution forward): out-side `[n, c_out, ho, wo]`,
/// weight `[c_out, c_in, kh, kw]`, image-side bias `[c_in]` → image side `[n, c_in, h, w]`.
pub fn backward_data(
    ctx: &GpuContext,
    g: &ConvGeom,
    src: &GpuBuffer,
    weight: &GpuBuffer,
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    let dst = ctx.alloc(g.n * g.c_in * g.h * g.w);
    let quads = g.w.div_ceil(g.stride).div_ceil(4);
    let items = g.n * g.h * g.stride * quads;
    let (gx, gz) = split_groups(items.div_ceil(WG.0));
    let gy = g.c_in.div_ceil(4).div_ceil(WG.1) as u32;
    let p = params(g, bias.is_some(), [gx, quads as u32, 0, 0]);
    let b = bias.unwrap_or(weight);
    ctx.launch(&GATHER_KERNEL, &p, &[(1, src), (2, weight), (3, b), (4, &dst)], [gx, gy, gz]);
    dst
}

/// Threads the backward-filter grid should have before the reduction is split (split-K).
const TARGET_THREADS: usize = 1 << 14;
/// Shortest reduction share per split.
const MIN_CHUNK: usize = 256;

/// Backward-filter: image `[n, c_in, h, w]`, out-side gradient `[n, c_out, ho, wo]`
/// → weight gradient `[c_out, c_in, kh, kw]`. The reduction over n·ho·wo is split
/// into chunks summed in order afterwards, so the result is deterministic.
pub fn backward_filter(ctx: &GpuContext, g: &ConvGeom, image: &GpuBuffer, grad_out: &GpuBuffer) -> GpuBuffer {
    let (k, m) = (g.k(), g.n * g.ho * g.wo);
    let (ktiles, cotiles) = (k.div_ceil(4), g.c_out.div_ceil(4));
    let want = TARGET_THREADS.div_ceil(ktiles * cotiles);
    let splits = want.clamp(1, (m / MIN_CHUNK).max(1)).min(super::context::MAX_GROUPS as usize);
    let chunk = m.div_ceil(splits);
    let splits = m.div_ceil(chunk);
    let partial = ctx.alloc(splits * g.c_out * k);
    let p = params(g, false, [splits as u32, chunk as u32, 0, 0]);
    let groups = [ktiles.div_ceil(WG.0) as u32, cotiles.div_ceil(WG.1) as u32, splits as u32];
    ctx.launch(&BACKWARD_FILTER, &p, &[(1, image), (5, grad_out), (6, &partial)], groups);
    if splits == 1 {
        partial
    } else {
        reduce::sum_splits(ctx, &partial, splits, g.c_out * k)
    }
}
