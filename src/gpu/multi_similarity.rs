//! Launchers for multi_similarity.wgsl: the multi-similarity loss of similarities `[N, M]`,
//! forward (the rows' losses, then their mean by loss.wgsl's deterministic reduction) and
//! backward, one workgroup per row.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use super::loss::{reduce, Reduce};
use crate::cpu::multi_similarity::{MsGeom, Role};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/multi_similarity.wgsl");
pub const FORWARD: Kernel = Kernel { file: "multi_similarity.wgsl", source: SRC, entry: "forward" };
pub const BACKWARD: Kernel = Kernel { file: "multi_similarity.wgsl", source: SRC, entry: "backward" };

/// Mirrors `Params` in multi_similarity.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    m: u32,
    groups_x: u32,
    mining: u32,
    alpha: f32,
    beta: f32,
    base: f32,
    eps: f32,
    scale: f32,
    _p: [u32; 3],
}

/// The parameters and, on the device, the entries' role codes `[n, m]` ([`Role::code`]).
fn setup(ctx: &GpuContext, g: &MsGeom) -> (Params, GpuBuffer, [u32; 3]) {
    let (gx, gy) = split_groups(g.ce.n);
    let p = Params {
        n: g.ce.n as u32,
        m: g.ce.m as u32,
        groups_x: gx,
        mining: g.mining.is_some() as u32,
        alpha: g.alpha,
        beta: g.beta,
        base: g.base,
        eps: g.mining.unwrap_or(0.0),
        scale: 1.0 / g.ce.counted as f32,
        _p: [0; 3],
    };
    let codes: Vec<f32> = g.roles().into_iter().map(Role::code).collect();
    (p, ctx.upload(&codes), [gx, gy, 1])
}

/// The mean over rows with positives of their loss → a `[1]` buffer; sim: `[n, m]`.
pub fn forward(ctx: &GpuContext, sim: &GpuBuffer, g: &MsGeom) -> GpuBuffer {
    let (p, roles, groups) = setup(ctx, g);
    let rows = ctx.alloc(g.ce.n);
    ctx.launch(&FORWARD, &p, &[(1, sim), (2, &roles), (3, &rows)], groups);
    reduce(ctx, Reduce::Sum, &rows, None, p.scale)
}

/// Gradient of [`forward`] with respect to the similarities times the upstream scalar
/// `up: [1]` → `[n, m]`.
pub fn backward(ctx: &GpuContext, sim: &GpuBuffer, g: &MsGeom, up: &GpuBuffer) -> GpuBuffer {
    let (p, roles, groups) = setup(ctx, g);
    let dx = ctx.alloc(g.ce.n * g.ce.m);
    ctx.launch(&BACKWARD, &p, &[(1, sim), (2, &roles), (3, &dx), (4, up)], groups);
    dx
}
