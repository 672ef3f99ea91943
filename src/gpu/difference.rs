//! Launcher for difference.wgsl: SeqSLAM's mean-absolute-difference matrix, one tile.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel, MAX_GROUPS};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/difference.wgsl");
pub const MEAN_ABS_DIFF: Kernel = Kernel { file: "difference.wgsl", source: SRC, entry: "mean_abs_diff" };

/// Mirrors `Params` in difference.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    bq: u32,
    br: u32,
    dim: u32,
    groups_x: u32,
}

/// `out[i, j] = mean_f |q[i, f] − r[j, f]|` for `q: [bq, dim]`, `r: [br, dim]` → `[bq, br]`.
pub fn mean_abs_diff(ctx: &GpuContext, q: &GpuBuffer, r: &GpuBuffer, bq: usize, br: usize, dim: usize) -> GpuBuffer {
    assert!(bq.div_ceil(16) <= MAX_GROUPS as usize, "query tile too tall");
    let out = ctx.alloc(bq * br);
    let (gx, gz) = split_groups(br.div_ceil(64));
    let p = Params { bq: bq as u32, br: br as u32, dim: dim as u32, groups_x: gx };
    ctx.launch(&MEAN_ABS_DIFF, &p, &[(1, q), (2, r), (3, &out)], [gx, bq.div_ceil(16) as u32, gz]);
    out
}
