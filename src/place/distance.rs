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

pub use super::kernels::{distance_rows, matrix};

use super::kernels::for_each_tile;
use super::Descriptors;
use crate::error::Result;
use crate::Backend;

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
