//! Cosine distance matrices, queries × references, of (sequence) descriptors.
//!
//! Distance = 1 − cosine similarity, in [0, 2]. Sequence descriptors of length n
//! ([`super::sequence`]) are never built: their dot product is the sum of n
//! frame-level dot products along a diagonal, so a tile of queries × references
//! needs the frame dot products of the tile plus a halo of n − 1 earlier frames,
//! and the cost does not grow with n. Work goes tile by tile (query blocks ×
//! reference blocks), so memory stays bounded: [`best_k`] keeps only the k nearest
//! references per query, [`matrix`] the full matrix (for display and small sets),
//! [`Grid`] a subsampled one for heatmaps of large sets.

use super::{sequence, Descriptors};
use crate::cpu::gemm::{sgemm, Mat};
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

/// A reference index and its distance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    pub index: usize,
    pub distance: f32,
}

/// The `k` nearest, best first; ties go to the lower index.
#[derive(Clone, Debug, Default)]
pub struct TopK {
    k: usize,
    pub best: Vec<Neighbour>,
}

impl TopK {
    pub fn new(k: usize) -> Self {
        TopK { k, best: Vec::with_capacity(k + 1) }
    }
    /// Offers one candidate; a NaN distance is never kept.
    pub fn offer(&mut self, index: usize, distance: f32) {
        if distance.is_nan() || (self.best.len() == self.k && distance >= self.best[self.k - 1].distance) {
            return;
        }
        let pos = self.best.partition_point(|b| b.distance <= distance);
        self.best.insert(pos, Neighbour { index, distance });
        self.best.truncate(self.k);
    }
}

/// A subsample of the distance matrix for display: rows `queries`, columns `references`
/// (sorted frame indices); `values: [queries.len(), references.len()]`.
#[derive(Clone, Debug)]
pub struct Grid {
    pub queries: Vec<usize>,
    pub references: Vec<usize>,
    pub values: Vec<f32>,
}

impl Grid {
    /// At most `max` evenly spaced frames per axis of an `nq × nr` matrix.
    pub fn even(nq: usize, nr: usize, max: usize) -> Self {
        let pick = |n: usize| -> Vec<usize> {
            let m = n.min(max.max(1));
            (0..m).map(|i| i * n / m).collect()
        };
        let (queries, references) = (pick(nq), pick(nr));
        let values = vec![f32::NAN; queries.len() * references.len()];
        Grid { queries, references, values }
    }
}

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
fn for_each_tile<S: Send>(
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

/// The `k` nearest references of every query for sequence length `n`:
/// `q: [Nq, F]`, `r: [Nr, F]` → `Nq` lists, best first. Memory: `O(k·Nq)` plus one tile
/// per block in flight. With `grid`, also fills that subsample of the matrix.
pub fn best_k(
    q: &Descriptors,
    r: &Descriptors,
    n: usize,
    k: usize,
    backend: Backend,
    grid: Option<&mut Grid>,
) -> Result<Vec<TopK>> {
    let (gq, gr) = grid.as_deref().map(|g| (g.queries.clone(), g.references.clone())).unwrap_or_default();
    // per block: its top-k lists and the grid rows (grid row index, values) of its queries
    type Block = (Vec<TopK>, Vec<(usize, Vec<f32>)>);
    let blocks = for_each_tile(q, r, n, backend, Block::default, |(tops, rows), q0, r0, bq, br, tile| {
        if tops.is_empty() {
            *tops = vec![TopK::new(k); bq];
            *rows = (gq.iter().enumerate())
                .filter(|(_, &t)| t >= q0 && t < q0 + bq)
                .map(|(row, _)| (row, vec![f32::NAN; gr.len()]))
                .collect();
        }
        for (i, top) in tops.iter_mut().enumerate() {
            for (j, &d) in tile[i * br..(i + 1) * br].iter().enumerate() {
                top.offer(r0 + j, d);
            }
        }
        for (row, vals) in rows.iter_mut() {
            let i = gq[*row] - q0;
            for (c, &s) in gr.iter().enumerate() {
                if s >= r0 && s < r0 + br {
                    vals[c] = tile[i * br + s - r0];
                }
            }
        }
    })?;
    let mut out = Vec::with_capacity(q.len());
    let mut grid = grid;
    for (tops, rows) in blocks {
        out.extend(tops);
        if let Some(g) = grid.as_deref_mut() {
            let nc = g.references.len();
            for (row, vals) in rows {
                g.values[row * nc..(row + 1) * nc].copy_from_slice(&vals);
            }
        }
    }
    Ok(out)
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

/// The paper's display normalisation of a distance matrix `m: [nq, nr]`: entry (i, j)
/// divided by √m[i, i]·√m[j, j] (each row and column by the square root of its diagonal
/// entry). Rows or columns without a positive diagonal entry are left as they are.
pub fn normalise_diagonal(m: &[f32], nq: usize, nr: usize) -> Vec<f32> {
    let d = nq.min(nr);
    let scale = |i: usize| if i < d && m[i * nr + i] > 0.0 { m[i * nr + i].sqrt() } else { 1.0 };
    let (rs, cs): (Vec<f32>, Vec<f32>) = ((0..nq).map(scale).collect(), (0..nr).map(scale).collect());
    let mut out = m.to_vec();
    for i in 0..nq {
        for j in 0..nr {
            out[i * nr + j] /= rs[i] * cs[j];
        }
    }
    out
}
