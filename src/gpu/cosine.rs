//! Launchers for cosine.wgsl: frame-level dot products of a tile, then cosine
//! distances of sequence descriptors from them (see [`crate::place::distance`]).

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel, MAX_GROUPS};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/cosine.wgsl");
pub const DOTS: Kernel = Kernel { file: "cosine.wgsl", source: SRC, entry: "dots" };
pub const SEQ_DISTANCE: Kernel = Kernel { file: "cosine.wgsl", source: SRC, entry: "seq_distance" };

/// Mirrors `Params` in cosine.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Default)]
struct Params {
    rows_q: u32,
    rows_r: u32,
    dim: u32,
    n: u32,
    qa: u32,
    ra: u32,
    q0: u32,
    r0: u32,
    bq: u32,
    br: u32,
    groups_x: u32,
    _pad: u32,
}

/// One tile's geometry: query rows `qa..` (`rows_q` of them) and reference rows `ra..`
/// (`rows_r`) are uploaded; distances are wanted for queries `q0..q0+bq`, references
/// `r0..r0+br` (global frame indices, `qa ≤ q0`, `ra ≤ r0`).
#[derive(Clone, Copy, Debug)]
pub struct TileGeom {
    pub qa: usize,
    pub rows_q: usize,
    pub ra: usize,
    pub rows_r: usize,
    pub q0: usize,
    pub bq: usize,
    pub r0: usize,
    pub br: usize,
}

/// One side of a tile on the device: rows `[rows, dim]` and the squared sequence norms of
/// the rows wanted as outputs.
pub struct Side<'a> {
    pub rows: &'a GpuBuffer,
    pub norms2: &'a GpuBuffer,
}

/// Distances `[bq, br]` of sequence length `n` for one tile: `q.rows: [rows_q, dim]`,
/// `r.rows: [rows_r, dim]`, `q.norms2: [bq]`, `r.norms2: [br]`.
pub fn seq_distance_tile(ctx: &GpuContext, g: TileGeom, dim: usize, n: usize, q: Side, r: Side) -> GpuBuffer {
    assert!(
        g.rows_q.div_ceil(16) <= MAX_GROUPS as usize && g.bq.div_ceil(4) <= MAX_GROUPS as usize,
        "query tile too tall"
    );
    let dots = ctx.alloc(g.rows_q * g.rows_r);
    let (gx, gz) = split_groups(g.rows_r.div_ceil(4 * 16));
    let mut p = Params {
        rows_q: g.rows_q as u32,
        rows_r: g.rows_r as u32,
        dim: dim as u32,
        n: n as u32,
        qa: g.qa as u32,
        ra: g.ra as u32,
        q0: g.q0 as u32,
        r0: g.r0 as u32,
        bq: g.bq as u32,
        br: g.br as u32,
        groups_x: gx,
        _pad: 0,
    };
    ctx.launch(&DOTS, &p, &[(1, q.rows), (2, r.rows), (3, &dots)], [gx, g.rows_q.div_ceil(16) as u32, gz]);
    let out = ctx.alloc(g.bq * g.br);
    let (gx, gz) = split_groups(g.br.div_ceil(64));
    p.groups_x = gx;
    ctx.launch(
        &SEQ_DISTANCE,
        &p,
        &[(4, &dots), (5, q.norms2), (6, r.norms2), (7, &out)],
        [gx, g.bq.div_ceil(4) as u32, gz],
    );
    out
}
