//! The conv launchers, in terms of [`ConvGeom`]'s three primitives.
//!
//! Two implementations per primitive, both tested against the CPU reference:
//! - explicit GEMM (the default): im2col.wgsl lays the operands out padded and
//!   reduction-major in pooled workspace ([`GpuContext::scratch`]), gemm.wgsl multiplies
//!   them with vec4 loads, and for backward-data col2im gathers the column gradient back
//!   (no atomics). The forward writes NCHW straight from the GEMM's epilogue.
//! - implicit GEMM / direct gather: conv2d.wgsl (forward, backward-filter) and
//!   conv_transpose2d.wgsl (the stride-skipping gather), no workspace.
//!
//! `LOOPGAN_CONV=direct` selects the second (for comparison benchmarks).

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use super::gemm::{self, Block, Dims, OutMap};
use super::reduce;
use crate::shape::ConvGeom;
use bytemuck::{Pod, Zeroable};

const CONV: &str = include_str!("../../shaders/conv2d.wgsl");
const GATHER: &str = include_str!("../../shaders/conv_transpose2d.wgsl");
const LAYOUT: &str = include_str!("../../shaders/im2col.wgsl");

pub const FORWARD: Kernel = Kernel { file: "conv2d.wgsl", source: CONV, entry: "forward" };
pub const BACKWARD_FILTER: Kernel = Kernel { file: "conv2d.wgsl", source: CONV, entry: "backward_filter" };
pub const GATHER_KERNEL: Kernel = Kernel { file: "conv_transpose2d.wgsl", source: GATHER, entry: "gather" };
pub const IM2COL: Kernel = Kernel { file: "im2col.wgsl", source: LAYOUT, entry: "im2col" };
pub const RELAYOUT: Kernel = Kernel { file: "im2col.wgsl", source: LAYOUT, entry: "relayout" };
pub const COL2IM: Kernel = Kernel { file: "im2col.wgsl", source: LAYOUT, entry: "col2im" };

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
pub fn direct_forward(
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
pub fn direct_backward_data(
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
pub fn direct_backward_filter(ctx: &GpuContext, g: &ConvGeom, image: &GpuBuffer, grad_out: &GpuBuffer) -> GpuBuffer {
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

/// Whether `LOOPGAN_CONV=direct` asks for the implicit-GEMM / gather kernels (read once).
fn direct() -> bool {
    static D: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *D.get_or_init(|| std::env::var("LOOPGAN_CONV").is_ok_and(|v| v == "direct"))
}

/// Forward: image `[n, c_in, h, w]`, weight `[c_out, c_in, kh, kw]`, bias `[c_out]` → `[n, c_out, ho, wo]`.
pub fn forward(
    ctx: &GpuContext,
    g: &ConvGeom,
    image: &GpuBuffer,
    weight: &GpuBuffer,
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    if direct() {
        return direct_forward(ctx, g, image, weight, bias);
    }
    gemm_forward(ctx, g, image, weight, bias)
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
    if direct() {
        return direct_backward_data(ctx, g, src, weight, bias);
    }
    gemm_backward_data(ctx, g, src, weight, bias)
}

/// Backward-filter: image `[n, c_in, h, w]`, out-side gradient `[n, c_out, ho, wo]`
/// → weight gradient `[c_out, c_in, kh, kw]` (split-K partials summed in order: deterministic).
pub fn backward_filter(ctx: &GpuContext, g: &ConvGeom, image: &GpuBuffer, grad_out: &GpuBuffer) -> GpuBuffer {
    if direct() {
        return direct_backward_filter(ctx, g, image, grad_out);
    }
    gemm_backward_filter(ctx, g, image, grad_out)
}

fn pad(v: usize, to: usize) -> usize {
    v.div_ceil(to) * to
}

/// Mirrors `Params` in im2col.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LayoutParams {
    geom: [u32; 12],
    rows: u32,
    cols: u32,
    width: u32,
    groups_x: u32,
    di: u32,
    si1: u32,
    si0: u32,
    k_major: u32,
    dj: u32,
    sj1: u32,
    sj0: u32,
    _p: u32,
}

impl LayoutParams {
    fn new(g: &ConvGeom, has_bias: bool, (rows, cols, width): (usize, usize, usize)) -> Self {
        let u = |v: usize| v as u32;
        LayoutParams {
            geom: params(g, has_bias, [0; 4]).geom,
            rows: u(rows),
            cols: u(cols),
            width: u(width),
            groups_x: 0,
            di: u32::MAX,
            si1: 0,
            si0: 0,
            k_major: 0,
            dj: u32::MAX,
            sj1: 0,
            sj0: 0,
            _p: 0,
        }
    }
}

/// Columns each im2col / relayout / col2im thread writes (`RUN` in im2col.wgsl).
const RUN: usize = 16;

/// Launches a 64-wide 1-D layout kernel over `items` threads.
fn launch_layout(ctx: &GpuContext, k: &Kernel, mut p: LayoutParams, items: usize, bindings: &[(u32, &GpuBuffer)]) {
    let (gx, gz) = split_groups(items.div_ceil(64));
    p.groups_x = gx;
    ctx.launch(k, &p, bindings, [gx, 1, gz]);
}

/// im2col of `image` into workspace: k-major `[k, pp]` (pixels padded to `pp`) or
/// pixel-major `[p, kp]`.
fn im2col(ctx: &GpuContext, g: &ConvGeom, image: &GpuBuffer, k_major: bool, align: usize) -> (GpuBuffer, usize) {
    let (k, m) = (g.k(), g.n * g.ho * g.wo);
    let (rows, cols) = if k_major { (k, m) } else { (m, k) };
    let width = pad(cols, align);
    let col = ctx.scratch(rows * width);
    let mut p = LayoutParams::new(g, false, (rows, cols, width));
    p.k_major = k_major as u32;
    launch_layout(ctx, &IM2COL, p, rows * width.div_ceil(RUN), &[(1, image), (2, &col)]);
    (col, width)
}

/// `dst[i, j] = src[(i / di)·si1 + (i % di)·si0 + (j / dj)·sj1 + (j % dj)·sj0]` for
/// `i < rows`, `j < cols`, zero-padded to `width` columns, into workspace.
fn relayout(
    ctx: &GpuContext,
    g: &ConvGeom,
    src: &GpuBuffer,
    (rows, cols, width): (usize, usize, usize),
    i: (usize, usize, usize),
    j: (usize, usize, usize),
) -> GpuBuffer {
    let dst = ctx.scratch(rows * width);
    let u = |v: usize| v.min(u32::MAX as usize) as u32;
    let mut p = LayoutParams::new(g, false, (rows, cols, width));
    (p.di, p.si1, p.si0) = (u(i.0), u(i.1), u(i.2));
    (p.dj, p.sj1, p.sj0) = (u(j.0), u(j.1), u(j.2));
    launch_layout(ctx, &RELAYOUT, p, rows * width.div_ceil(RUN), &[(1, src), (2, &dst)]);
    dst
}

/// An index that never divides: `(i / NONE, i % NONE) = (0, i)`.
const NONE: usize = u32::MAX as usize;

/// Forward as `out[img, co, pix] = Σ_k Wᵀ[k, co]·col[k, (img, pix)]`.
fn gemm_forward(
    ctx: &GpuContext,
    g: &ConvGeom,
    image: &GpuBuffer,
    weight: &GpuBuffer,
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    let block = Block::for_adapter(ctx);
    let (k, plane) = (g.k(), g.ho * g.wo);
    let m = g.n * plane;
    let cop = pad(g.c_out, block.m_align());
    let wt = relayout(ctx, g, weight, (k, g.c_out, cop), (NONE, 0, 1), (NONE, 0, k));
    let (col, pp) = im2col(ctx, g, image, true, block.n_align());
    let out = ctx.alloc(g.n * g.c_out * plane);
    let map = OutMap { m_stride: plane, n_div: plane, n_q_stride: g.c_out * plane, split_stride: 0 };
    let d = Dims { m: g.c_out, n: m, r: k, mp: cop, np: pp };
    gemm::gemm_into(ctx, block, d, &wt, &col, bias, map, (1, k), &out);
    out
}

/// Backward-data as `colgrad[k, (img, pix)] = Σ_co W[co, k]·dy[img, co, pix]`, then col2im.
fn gemm_backward_data(
    ctx: &GpuContext,
    g: &ConvGeom,
    src: &GpuBuffer,
    weight: &GpuBuffer,
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    let block = Block::for_adapter(ctx);
    let (k, plane) = (g.k(), g.ho * g.wo);
    let m = g.n * plane;
    let kp = pad(k, block.m_align());
    let wpad;
    let w = if kp == k {
        weight
    } else {
        wpad = relayout(ctx, g, weight, (g.c_out, k, kp), (NONE, 0, k), (NONE, 0, 1));
        &wpad
    };
    let pp = pad(m, block.n_align());
    let dy = relayout(ctx, g, src, (g.c_out, m, pp), (NONE, 0, plane), (plane, g.c_out * plane, 1));
    let colgrad = ctx.scratch(k * pp);
    let d = Dims { m: k, n: m, r: g.c_out, mp: kp, np: pp };
    let map = OutMap { m_stride: pp, n_div: NONE, n_q_stride: 0, split_stride: 0 };
    gemm::gemm_into(ctx, block, d, w, &dy, None, map, (1, g.c_out), &colgrad);
    let dst = ctx.alloc(g.n * g.c_in * g.h * g.w);
    let p = LayoutParams::new(g, bias.is_some(), (0, 0, pp));
    let b = bias.unwrap_or(&colgrad);
    launch_layout(ctx, &COL2IM, p, g.n * g.c_in * g.h * g.w.div_ceil(RUN), &[(1, &colgrad), (3, b), (4, &dst)]);
    dst
}

/// Backward-filter as `dW[co, k] = Σ_(img, pix) dyᵀ[(img, pix), co]·colᵀ[(img, pix), k]`,
/// the reduction split (split-K) when the output alone has too few tiles.
fn gemm_backward_filter(ctx: &GpuContext, g: &ConvGeom, image: &GpuBuffer, grad_out: &GpuBuffer) -> GpuBuffer {
    let block = Block::for_adapter(ctx);
    let (k, plane) = (g.k(), g.ho * g.wo);
    let m = g.n * plane;
    let cop = pad(g.c_out, block.m_align());
    let dyt = relayout(ctx, g, grad_out, (m, g.c_out, cop), (plane, g.c_out * plane, 1), (NONE, 0, plane));
    let (colt, kp) = im2col(ctx, g, image, false, block.n_align());
    let tiles = (cop / block.m_align()) * (kp / block.n_align());
    let want = TARGET_THREADS.div_ceil(tiles);
    let splits = want.clamp(1, (m / MIN_CHUNK).max(1)).min(super::context::MAX_GROUPS as usize);
    let chunk = m.div_ceil(splits);
    let splits = m.div_ceil(chunk);
    let d = Dims { m: g.c_out, n: k, r: m, mp: cop, np: kp };
    let map = OutMap::row_major(g.c_out, k);
    if splits == 1 {
        let out = ctx.alloc(g.c_out * k);
        gemm::gemm_into(ctx, block, d, &dyt, &colt, None, map, (1, chunk), &out);
        return out;
    }
    let partial = ctx.scratch(splits * g.c_out * k);
    gemm::gemm_into(ctx, block, d, &dyt, &colt, None, map, (splits, chunk), &partial);
    reduce::sum_splits(ctx, &partial, splits, g.c_out * k)
}
