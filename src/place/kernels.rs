//! Place recognition's kernels on the chosen backend: the one place that switches between
//! the CPU reference ([`crate::cpu`]: sgemm, the SIMD difference matrices) and the WGSL
//! kernels ([`crate::gpu::cosine`], [`crate::gpu::difference`]). Above it, distances,
//! sequences and SeqSLAM are written once for both backends.
//!
//! Cosine distances go tile by tile (query blocks × reference blocks) so memory stays
//! bounded; SeqSLAM's difference matrix comes a block of query rows at a time.

use super::{sequence, Descriptors};
use crate::cpu::{
    self,
    gemm::{sgemm, Mat},
};
use crate::error::{Error, Result};
use crate::gpu::{
    self,
    cosine::{Side, TileGeom},
};
use crate::Backend;
use rayon::prelude::*;

/// Query rows per tile.
const TILE_Q: usize = 256;
/// Reference rows per tile.
const TILE_R: usize = 2048;

/// Frame-level squared norms `[N]`.
fn frame_sq(d: &Descriptors) -> Vec<f32> {
    (0..d.len()).map(|i| d.row(i).iter().map(|&v| v as f64 * v as f64).sum::<f64>() as f32).collect()
}

/// The halo'd geometry of the tile with outputs `q0..q1 × r0..r1`.
fn geom(q0: usize, q1: usize, r0: usize, r1: usize, n: usize) -> TileGeom {
    let (qa, ra) = (q0.saturating_sub(n - 1), r0.saturating_sub(n - 1));
    TileGeom { qa, rows_q: q1 - qa, ra, rows_r: r1 - ra, q0, bq: q1 - q0, r0, br: r1 - r0 }
}

/// CPU: distances `[bq, br]` of one tile, from frame dot products (`sgemm`) summed along diagonals.
fn tile_cpu(q: &Descriptors, r: &Descriptors, g: TileGeom, n: usize, qn2: &[f32], rn2: &[f32]) -> Vec<f32> {
    let mut dots = vec![0.0f32; g.rows_q * g.rows_r];
    sgemm(
        (g.rows_q, g.rows_r, q.dim),
        Mat::n(q.rows(g.qa..g.qa + g.rows_q)),
        Mat::t(r.rows(g.ra..g.ra + g.rows_r)),
        &mut dots,
        false,
        1,
    );
    let mut out = vec![0.0f32; g.bq * g.br];
    for i in 0..g.bq {
        let t = g.q0 + i;
        let row = &mut out[i * g.br..(i + 1) * g.br];
        for (j, o) in row.iter_mut().enumerate() {
            let s = g.r0 + j;
            let mut acc = 0.0f32;
            for k in 0..n {
                acc += dots[(t.saturating_sub(k) - g.qa) * g.rows_r + s.saturating_sub(k) - g.ra];
            }
            let denom = qn2[t].sqrt() * rn2[s].sqrt();
            *o = if denom > 0.0 { 1.0 - acc / denom } else { 1.0 };
        }
    }
    out
}

fn check(q: &Descriptors, r: &Descriptors, n: usize) -> Result<()> {
    if q.dim != r.dim {
        return Err(Error::Invalid(format!(
            "cosine distance: query descriptors have {} values, reference descriptors {}",
            q.dim, r.dim
        )));
    }
    if n == 0 {
        return Err(Error::Invalid("sequence length must be at least 1".into()));
    }
    if q.is_empty() || r.is_empty() {
        return Err(Error::Invalid("cosine distance: no queries or no references".into()));
    }
    Ok(())
}

/// Calls `visit(q0, r0, bq, br, tile)` for every tile of the distance matrix of sequence
/// length `n`, one query block at a time (`visit` sees each block's tiles in reference order).
/// CPU blocks run in parallel; `visit` gets `&mut S` from `init()` per block.
pub(super) fn for_each_tile<S: Send>(
    q: &Descriptors,
    r: &Descriptors,
    n: usize,
    backend: Backend,
    init: impl Fn() -> S + Sync,
    visit: impl Fn(&mut S, usize, usize, usize, usize, &[f32]) + Sync,
) -> Result<Vec<S>> {
    check(q, r, n)?;
    let (qn2, rn2) = (sequence::squared_norms(&frame_sq(q), n), sequence::squared_norms(&frame_sq(r), n));
    let (nq, nr) = (q.len(), r.len());
    let blocks: Vec<usize> = (0..nq).step_by(TILE_Q).collect();
    match backend {
        Backend::Cpu => Ok(blocks
            .par_iter()
            .map(|&q0| {
                let q1 = (q0 + TILE_Q).min(nq);
                let mut st = init();
                for r0 in (0..nr).step_by(TILE_R) {
                    let r1 = (r0 + TILE_R).min(nr);
                    let g = geom(q0, q1, r0, r1, n);
                    let tile = tile_cpu(q, r, g, n, &qn2, &rn2);
                    visit(&mut st, q0, r0, g.bq, g.br, &tile);
                }
                st
            })
            .collect()),
        Backend::Gpu => {
            let ctx = gpu::context()?;
            let mut out = Vec::with_capacity(blocks.len());
            for &q0 in &blocks {
                let q1 = (q0 + TILE_Q).min(nq);
                let mut st = init();
                let g0 = geom(q0, q1, 0, 1, n);
                let qb = ctx.upload(q.rows(g0.qa..q1));
                let qnb = ctx.upload(&qn2[q0..q1]);
                for r0 in (0..nr).step_by(TILE_R) {
                    let r1 = (r0 + TILE_R).min(nr);
                    let g = geom(q0, q1, r0, r1, n);
                    let rb = ctx.upload(r.rows(g.ra..r1));
                    let rnb = ctx.upload(&rn2[r0..r1]);
                    let d = gpu::cosine::seq_distance_tile(
                        ctx,
                        g,
                        q.dim,
                        n,
                        Side { rows: &qb, norms2: &qnb },
                        Side { rows: &rb, norms2: &rnb },
                    );
                    let tile = ctx.download(&d)?;
                    visit(&mut st, q0, r0, g.bq, g.br, &tile);
                }
                out.push(st);
            }
            Ok(out)
        }
    }
}

/// The full distance matrix `[Nq, Nr]` for sequence length `n` (for display and small sets).
pub fn matrix(q: &Descriptors, r: &Descriptors, n: usize, backend: Backend) -> Result<Vec<f32>> {
    let nr = r.len();
    let blocks = for_each_tile(
        q,
        r,
        n,
        backend,
        || (usize::MAX, Vec::<f32>::new()),
        |(start, rows), q0, r0, bq, br, tile| {
            if rows.is_empty() {
                *start = q0;
                *rows = vec![0.0; bq * nr];
            }
            for i in 0..bq {
                rows[i * nr + r0..i * nr + r0 + br].copy_from_slice(&tile[i * br..(i + 1) * br]);
            }
        },
    )?;
    Ok(blocks.into_iter().flat_map(|(_, rows)| rows).collect())
}

/// The single-frame (n = 1) distance rows of queries `q0..q1`: `[q1 − q0, Nr]`, query-major
/// (the blocks [`super::seqslam::sequence_search`] streams over).
pub fn distance_rows(q: &Descriptors, r: &Descriptors, q0: usize, q1: usize, backend: Backend) -> Result<Vec<f32>> {
    if q0 >= q1 || q1 > q.len() {
        return Err(Error::Invalid(format!("distance rows {q0}..{q1} of {} queries", q.len())));
    }
    let sub = |a: usize, b: usize| Descriptors { dim: q.dim, data: q.rows(a..b).to_vec() };
    match backend {
        Backend::Gpu => matrix(&sub(q0, q1), r, 1, backend),
        // [`matrix`] runs its query tiles in parallel, and one block is about one tile: split
        // it finer so every core has rows to do
        Backend::Cpu => {
            const ROWS: usize = 32;
            let starts: Vec<usize> = (q0..q1).step_by(ROWS).collect();
            let parts: Vec<Vec<f32>> = starts
                .par_iter()
                .map(|&a| matrix(&sub(a, (a + ROWS).min(q1)), r, 1, backend))
                .collect::<Result<_>>()?;
            Ok(parts.concat())
        }
    }
}

/// References per GPU tile of the difference matrix.
const DIFF_TILE_R: usize = 4096;

/// The difference matrix for queries `q0..q1`: `[q1 − q0, Nr]`, query-major.
pub fn difference_rows(q: &Descriptors, r: &Descriptors, q0: usize, q1: usize, backend: Backend) -> Result<Vec<f32>> {
    let nr = r.len();
    match backend {
        Backend::Cpu => Ok(cpu::difference::matrix(q.rows(q0..q1), r.rows(0..nr), q.dim)),
        Backend::Gpu => {
            let mut out = vec![0.0f32; (q1 - q0) * nr];
            let ctx = gpu::context()?;
            let qb = ctx.upload(q.rows(q0..q1));
            for r0 in (0..nr).step_by(DIFF_TILE_R) {
                let r1 = (r0 + DIFF_TILE_R).min(nr);
                let rb = ctx.upload(r.rows(r0..r1));
                let d = ctx.download(&gpu::difference::mean_abs_diff(ctx, &qb, &rb, q1 - q0, r1 - r0, q.dim))?;
                for i in 0..q1 - q0 {
                    out[i * nr + r0..i * nr + r1].copy_from_slice(&d[i * (r1 - r0)..(i + 1) * (r1 - r0)]);
                }
            }
            Ok(out)
        }
    }
}

/// SeqSLAM's patch-normalised frames as the backend's difference kernel takes them: f32
/// rows, or (`quantise`) bytes for the CPU's integer kernel ([`crate::cpu::difference_u8`]);
/// the GPU runs its f32 kernel on the dequantised bytes (within f32 rounding of the CPU's).
pub(super) enum DifferenceFrames {
    Float { q: Descriptors, r: Descriptors },
    Bytes { q: Vec<u8>, r: Vec<u8>, dim: usize },
}

impl DifferenceFrames {
    /// From normalised frames `q: [Nq, dim]`, `r: [Nr, dim]`.
    pub(super) fn new(q: Vec<f32>, r: Vec<f32>, dim: usize, quantise: bool, backend: Backend) -> Self {
        if !quantise {
            return DifferenceFrames::Float { q: Descriptors { dim, data: q }, r: Descriptors { dim, data: r } };
        }
        let (qu, ru) = (cpu::difference_u8::quantise(&q), cpu::difference_u8::quantise(&r));
        match backend {
            Backend::Cpu => DifferenceFrames::Bytes { q: qu, r: ru, dim },
            Backend::Gpu => DifferenceFrames::Float {
                q: Descriptors { dim, data: cpu::difference_u8::dequantise(&qu) },
                r: Descriptors { dim, data: cpu::difference_u8::dequantise(&ru) },
            },
        }
    }

    /// The difference matrix's rows of queries `q0..q1`: `[q1 − q0, Nr]`, query-major.
    pub(super) fn rows(&self, q0: usize, q1: usize, backend: Backend) -> Result<Vec<f32>> {
        match self {
            DifferenceFrames::Float { q, r } => difference_rows(q, r, q0, q1, backend),
            DifferenceFrames::Bytes { q, r, dim } => Ok(cpu::difference_u8::matrix(&q[q0 * dim..q1 * dim], r, *dim)),
        }
    }
}
