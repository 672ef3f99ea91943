//! SeqSLAM as in OpenSeqSLAM (Milford & Wyeth 2012; README § Methods).
//!
//! 1. Patch normalisation: each 8×8 patch of a grey frame to zero mean and unit
//!    standard deviation (a constant patch becomes 0; edge patches of frames whose
//!    size is not a multiple of 8 are normalised as the smaller patches they are).
//! 2. Difference matrix D[q, r] = mean absolute difference of the normalised frames.
//! 3. Local contrast enhancement along the reference axis: each D[q, r] becomes
//!    (D[q, r] − μ) / σ over references r − R/2 ..= r + R/2 (clipped at the ends;
//!    σ with the n − 1 divisor, as MATLAB's `std`; R = 10), then the whole matrix is
//!    shifted so its minimum is 0.
//! 4. Trajectory search: for query q, the ds + 1 queries q − ds/2 ..= q − ds/2 + ds
//!    (OpenSeqSLAM's window, centred on q) against references s + ⌊k·v⌋, k = 0..=ds,
//!    for velocities v = 0.8, 0.9, …, 1.2; a trajectory past the last reference costs ∞.
//!    Each start s keeps its cheapest velocity. Queries without a full window (the
//!    first and last ds/2) get no match, as in OpenSeqSLAM.
//! 5. The match is the cheapest start s (the reference reported is the one the
//!    trajectory passes at q, s + ⌊ds/2·v⌋); its score is best cost / best cost of the
//!    starts outside s ± R/2 (lower is better); confidence = 1 − score.
//!
//! Steps 3–5 are [`sequence_search`], which takes any difference or distance matrix
//! block by block: the `seqslam-*` methods of descriptors run it on their cosine
//! distances (SeqCNNSLAM's idea), with or without the enhancement.
//!
//! It scales by streaming over blocks of queries: only a block's columns of D (plus
//! the ds-frame halo) are ever in memory, D is computed tile by tile (on the CPU by
//! [`crate::cpu::difference`]: AVX-512 or AVX2 register blocks over reference tiles that
//! stay in cache; on the GPU when that backend is chosen), and the global shift of step 3 is applied at the end (a
//! constant added to every cell adds (ds + 1)× it to every trajectory and so does not
//! change which one is cheapest).
//!
//! [`enhance_column`] and [`search`] work on any block of a difference (or distance)
//! matrix, so other sequence matchers can reuse them.

mod enhance;
mod patch_norm;
mod search;

pub use enhance::enhance_column;
pub use patch_norm::patch_normalise;
pub use search::{search, Found};

use super::distance::Grid;
use super::kernels;
use super::metrics::QueryMatch;
use super::Descriptors;
use crate::cpu;
use crate::error::{Error, Result};
use crate::Backend;
use rayon::prelude::*;

/// OpenSeqSLAM's parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Patch side of the normalisation (8).
    pub patch: usize,
    /// Contrast-enhancement window along the reference axis (10).
    pub enhance_window: usize,
    /// Trajectory length: ds + 1 queries (10).
    pub ds: usize,
    /// Velocities in hundredths of a reference frame per query frame (80, 90, …, 120).
    pub velocities: Vec<usize>,
    /// Starts within ± this/2 of the best are excluded from the second best (10).
    pub match_window: usize,
    /// Candidates kept per query (for R@5 and R@10).
    pub k: usize,
    /// Round the patch-normalised values to multiples of 1/16 (bytes) before the difference
    /// matrix ([`crate::cpu::difference_u8`]): each value off by at most 1/32, the whole SeqSLAM
    /// ~3× faster on the CPU (README: measured on Zen 1). Off by default (OpenSeqSLAM's f32).
    pub quantise: bool,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            patch: 8,
            enhance_window: 10,
            ds: 10,
            velocities: vec![80, 90, 100, 110, 120],
            match_window: 10,
            k: super::metrics::CANDIDATES,
            quantise: false,
        }
    }
}

/// Queries per streamed block.
const BLOCK_Q: usize = 512;

/// What [`seqslam`] returns.
#[derive(Clone, Debug)]
pub struct Output {
    /// One per query; `None` for queries without a full trajectory window.
    pub matches: Vec<Option<QueryMatch>>,
    /// The global minimum of the enhanced matrix (subtracted by the shift).
    pub min_enhanced: f64,
}

/// SeqSLAM of grey frames `q: [Nq, H·W]` against `r: [Nr, H·W]` (frames of `h × w`),
/// already patch-normalised or not (`normalise`). With `grid`, also fills that
/// subsample of the shifted, enhanced difference matrix.
pub fn seqslam(
    q: &Descriptors,
    r: &Descriptors,
    (h, w): (usize, usize),
    p: &Params,
    backend: Backend,
    grid: Option<&mut Grid>,
) -> Result<Output> {
    if q.dim != r.dim || q.dim != h * w {
        return Err(Error::Invalid(format!(
            "seqslam: frames of {} (queries) and {} (references) values, expected {h}×{w}",
            q.dim, r.dim
        )));
    }
    if p.ds == 0 || p.velocities.is_empty() || p.patch == 0 {
        return Err(Error::Invalid("seqslam: ds, patch size and velocities must be positive".into()));
    }
    let (dim, nq, nr) = (q.dim, q.len(), r.len());
    let normalise = |d: &Descriptors| patch_normalise(&d.data, h, w, p.patch);
    if p.quantise && dim > cpu::difference_u8::MAX_DIM {
        return Err(Error::Invalid(format!(
            "seqslam --quantise: frames of {dim} values, at most {} (leave --quantise off)",
            cpu::difference_u8::MAX_DIM
        )));
    }
    let frames = kernels::DifferenceFrames::new(normalise(q), normalise(r), dim, p.quantise, backend);
    sequence_search(nq, nr, p, true, |c0, c1| frames.rows(c0, c1, backend), grid)
}

/// SeqSLAM's confidence from the best and the second-best trajectory cost: 1 − best / second
/// (1 when there is no second, 0 when the second costs 0).
pub fn confidence(best: f64, second: f64) -> f64 {
    let score = if second.is_infinite() {
        0.0
    } else if second > 0.0 {
        best / second
    } else {
        1.0
    };
    1.0 - score
}

/// SeqSLAM's steps 3–5 on any `nq × nr` difference or distance matrix (lower = more alike):
/// `rows(q0, q1)` gives the rows of queries `q0..q1`, `[q1 − q0, nr]` query-major, and is
/// called once per block of queries (with its halo), so the matrix is never whole in memory.
/// With `enhance`, each row is contrast-enhanced ([`enhance_column`]) and the matrix shifted to
/// a minimum of 0, as in OpenSeqSLAM; without, the trajectories sum the matrix as it is.
/// `seqslam` runs it on mean absolute differences of patch-normalised frames; the
/// `seqslam-*` methods of descriptors on their cosine distances (as SeqCNNSLAM does).
pub fn sequence_search(
    nq: usize,
    nr: usize,
    p: &Params,
    enhance: bool,
    mut rows: impl FnMut(usize, usize) -> Result<Vec<f32>>,
    grid: Option<&mut Grid>,
) -> Result<Output> {
    if p.ds == 0 || p.velocities.is_empty() {
        return Err(Error::Invalid("sequence search: ds and velocities must be positive".into()));
    }
    let c = p.ds / 2;
    let mut raw: Vec<Option<Found>> = vec![None; nq];
    let mut gmin = f64::INFINITY;
    let mut grid_raw: Vec<(usize, usize, f32)> = Vec::new();
    for b0 in (0..nq).step_by(BLOCK_Q) {
        let b1 = (b0 + BLOCK_Q).min(nq);
        // columns needed: every query whose window overlaps a query of this block
        let (c0, c1) = (b0.saturating_sub(c), (b1 + p.ds - c).min(nq));
        let d = rows(c0, c1)?;
        if d.len() != (c1 - c0) * nr {
            return Err(Error::Invalid(format!(
                "sequence search: rows {c0}..{c1} came as {} values, expected {} × {nr}",
                d.len(),
                c1 - c0
            )));
        }
        let (enh, mins): (Vec<Vec<f32>>, Vec<f64>) = d
            .par_chunks(nr)
            .map(|col| {
                let e = if enhance { enhance_column(col, p.enhance_window) } else { col.to_vec() };
                let m = e.iter().fold(f64::INFINITY, |m, &v| m.min(v as f64));
                (e, m)
            })
            .unzip();
        drop(d);
        gmin = mins.into_iter().fold(gmin, f64::min);
        if let Some(g) = grid.as_deref() {
            for (row, &qi) in g.queries.iter().enumerate().filter(|(_, &qi)| qi >= b0 && qi < b1) {
                for (col, &ri) in g.references.iter().enumerate() {
                    grid_raw.push((row, col, enh[qi - c0][ri]));
                }
            }
        }
        let found: Vec<(usize, Found)> = (b0..b1)
            .into_par_iter()
            .filter(|&qi| qi >= c && qi - c + p.ds < nq)
            .map(|qi| {
                let cols: Vec<&[f32]> = (0..=p.ds).map(|k| enh[qi - c + k - c0].as_slice()).collect();
                (qi, search(&cols, p))
            })
            .collect();
        for (qi, f) in found {
            raw[qi] = Some(f);
        }
    }
    // without enhancement the costs are the distances themselves (≥ 0), and the score
    // best / second-best keeps its meaning as a ratio of distances
    let shift = if enhance { -gmin } else { 0.0 };
    if let Some(g) = grid {
        let nc = g.references.len();
        for (row, col, v) in grid_raw {
            g.values[row * nc + col] = (v as f64 + shift) as f32;
        }
    }
    let len = (p.ds + 1) as f64;
    let matches = raw
        .into_iter()
        .map(|f| {
            let (top, second) = f?;
            if top.is_empty() {
                return None;
            }
            let best = top[0].0 + len * shift;
            let second = second + len * shift;
            let candidates = top.iter().map(|&(_, s, v)| (s + c * v / 100).min(nr - 1)).collect();
            Some(QueryMatch { candidates, confidence: confidence(best, second) })
        })
        .collect();
    Ok(Output { matches, min_enhanced: gmin })
}
