//! Launchers for augment.wgsl: translation, cutout, brightness + contrast, saturation
//! over `x: [N, C, H, W]`, forward and backward.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/augment.wgsl");
pub const TRANSLATE: Kernel = Kernel { file: "augment.wgsl", source: SRC, entry: "translate" };
pub const CUTOUT: Kernel = Kernel { file: "augment.wgsl", source: SRC, entry: "cutout" };
pub const SAMPLE_MEAN: Kernel = Kernel { file: "augment.wgsl", source: SRC, entry: "sample_mean" };
pub const BRIGHTNESS_CONTRAST: Kernel = Kernel { file: "augment.wgsl", source: SRC, entry: "brightness_contrast" };
pub const SATURATION: Kernel = Kernel { file: "augment.wgsl", source: SRC, entry: "saturation" };

/// Mirrors `Params` in augment.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    c: u32,
    h: u32,
    w: u32,
    len: u32,
    groups_x: u32,
    flag: u32,
    _pad: u32,
}

/// `[N, C, H, W]`.
pub type Dims = [usize; 4];

fn params(d: Dims, len: usize, groups_x: u32, flag: bool) -> Params {
    Params {
        n: d[0] as u32,
        c: d[1] as u32,
        h: d[2] as u32,
        w: d[3] as u32,
        len: len as u32,
        groups_x,
        flag: flag as u32,
        _pad: 0,
    }
}

/// One thread per element of `len`.
fn elementwise(ctx: &GpuContext, k: &Kernel, d: Dims, len: usize, flag: bool, binds: &[(u32, &GpuBuffer)]) {
    let (gx, gy) = split_groups(len.div_ceil(256));
    ctx.launch(k, &params(d, len, gx, flag), binds, [gx, gy, 1]);
}

/// `y[n,c,i,j] = x[n,c,i−dy,j−dx]`, 0 outside; `backward` shifts the other way (the adjoint).
pub fn translate(ctx: &GpuContext, x: &GpuBuffer, d: Dims, shifts: &[(i32, i32)], backward: bool) -> GpuBuffer {
    // a shift of a whole frame or more empties it: clamp so the f32 copy is exact
    let (h, w) = (d[2] as i64, d[3] as i64);
    let prm: Vec<f32> = shifts
        .iter()
        .flat_map(|&(dy, dx)| [(dy as i64).clamp(-h, h) as f32, (dx as i64).clamp(-w, w) as f32])
        .collect();
    let prm = ctx.upload(&prm);
    let y = ctx.alloc(x.len());
    elementwise(ctx, &TRANSLATE, d, x.len(), backward, &[(1, x), (2, &y), (3, &prm)]);
    y
}

/// `y = x·mask` with each sample's box already clipped: `[y0, y1, x0, x1]`.
pub fn cutout(ctx: &GpuContext, x: &GpuBuffer, d: Dims, boxes: &[[usize; 4]]) -> GpuBuffer {
    let prm: Vec<f32> = boxes.iter().flat_map(|b| b.map(|v| v as f32)).collect();
    let prm = ctx.upload(&prm);
    let y = ctx.alloc(x.len());
    elementwise(ctx, &CUTOUT, d, x.len(), false, &[(1, x), (2, &y), (3, &prm)]);
    y
}

/// `y = c_n·(x − m_n) + m_n + b_n` (`b: None`: without the offset, which is the backward
/// applied to an upstream gradient), `m_n` the mean of sample n by a workgroup tree.
pub fn brightness_contrast(ctx: &GpuContext, x: &GpuBuffer, d: Dims, b: Option<&[f32]>, c: &[f32]) -> GpuBuffer {
    let means = ctx.scratch(d[0]);
    let (gx, gy) = split_groups(d[0]);
    ctx.launch(&SAMPLE_MEAN, &params(d, x.len(), gx, false), &[(1, x), (5, &means)], [gx, gy, 1]);
    let cb = ctx.upload(c);
    let bb = b.map(|b| ctx.upload(b));
    let y = ctx.alloc(x.len());
    // without an offset the kernel never reads prm2; bind c there to fill the slot
    let b_or_c = bb.as_ref().unwrap_or(&cb);
    elementwise(
        ctx,
        &BRIGHTNESS_CONTRAST,
        d,
        x.len(),
        b.is_some(),
        &[(1, x), (2, &y), (3, &cb), (4, b_or_c), (6, &means)],
    );
    y
}

/// `y = s_n·(x − μ) + μ`, μ the per-pixel mean over channels; its own adjoint.
pub fn saturation(ctx: &GpuContext, x: &GpuBuffer, d: Dims, s: &[f32]) -> GpuBuffer {
    let sb = ctx.upload(s);
    let y = ctx.alloc(x.len());
    elementwise(ctx, &SATURATION, d, d[0] * d[2] * d[3], false, &[(1, x), (2, &y), (3, &sb)]);
    y
}
