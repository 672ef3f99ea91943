//! SeqSLAM written the straightforward way, kept as the reference the optimised
//! `loopgan::place::seqslam` is held to: the difference matrix as plain sums of `|a − b|`
//! (16 partial sums, no blocking), the enhancement column by column, and the trajectory
//! search summing each velocity's trajectories from zero over whole columns.
//!
//! The search must give the optimised one's results bit for bit; the whole pipeline must
//! give the same candidates, with confidences within f32 roundings (the optimised
//! difference matrix sums `2·max(a, b) − a − b`, so its roundings differ).

#![allow(dead_code)]

use loopgan::place::distance::Grid;
use loopgan::place::metrics::QueryMatch;
use loopgan::place::seqslam::{patch_normalise, Params};
use loopgan::place::Descriptors;
use rayon::prelude::*;

const BLOCK_Q: usize = 256;

fn mean_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    // 16 independent partial sums let the compiler vectorise the loop
    let mut acc = [0.0f32; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..16 {
            acc[l] += (x[l] - y[l]).abs();
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| (x - y).abs()).sum();
    (acc.iter().sum::<f32>() + tail) / a.len().max(1) as f32
}

/// The difference matrix for queries `q0..q1`: `[q1 − q0, Nr]`, one pair at a time.
fn difference_rows(q: &Descriptors, r: &Descriptors, q0: usize, q1: usize) -> Vec<f32> {
    let nr = r.len();
    let mut out = vec![0.0f32; (q1 - q0) * nr];
    for i in 0..q1 - q0 {
        for j in 0..nr {
            out[i * nr + j] = mean_abs_diff(q.row(q0 + i), r.row(j));
        }
    }
    out
}

/// Contrast enhancement of one query's column `d: [Nr]` along the reference axis
/// (before the global shift). A window with σ = 0 gives 0.
fn enhance_column(d: &[f32], window: usize) -> Vec<f32> {
    let n = d.len();
    let half = window / 2;
    // f64 prefix sums: O(Nr) per column whatever the window
    let mut s1 = vec![0.0f64; n + 1];
    let mut s2 = vec![0.0f64; n + 1];
    for (i, &v) in d.iter().enumerate() {
        s1[i + 1] = s1[i] + v as f64;
        s2[i + 1] = s2[i] + v as f64 * v as f64;
    }
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
            let m = (b - a) as f64;
            let mean = (s1[b] - s1[a]) / m;
            let var = if m > 1.0 { ((s2[b] - s2[a]) - m * mean * mean).max(0.0) / (m - 1.0) } else { 0.0 };
            let sd = var.sqrt();
            if sd > 0.0 {
                ((d[i] as f64 - mean) / sd) as f32
            } else {
                0.0
            }
        })
        .collect()
}

/// One query's trajectory search over enhanced columns `cols` (ds + 1 of them, `[Nr]` each,
/// unshifted): the `k` cheapest starts as (cost, start, velocity), cheapest first, and the
/// cheapest cost outside ± match_window/2 of the best (∞ if none).
pub fn search(cols: &[&[f32]], p: &Params) -> Found {
    let nr = cols[0].len();
    let mut best = vec![(f64::INFINITY, 0usize); nr];
    let mut acc = vec![0.0f64; nr];
    for &v in &p.velocities {
        let reach = p.ds * v / 100;
        if reach >= nr {
            continue;
        }
        let valid = nr - reach;
        acc[..valid].fill(0.0);
        for (k, col) in cols.iter().enumerate() {
            let off = k * v / 100;
            for (a, &c) in acc[..valid].iter_mut().zip(&col[off..off + valid]) {
                *a += c as f64;
            }
        }
        for (b, &a) in best[..valid].iter_mut().zip(&acc[..valid]) {
            if a < b.0 {
                *b = (a, v);
            }
        }
    }
    let mut order: Vec<usize> = (0..nr).filter(|&s| best[s].0.is_finite()).collect();
    let kk = p.k.max(1).min(order.len());
    if kk == 0 {
        return (Vec::new(), f64::INFINITY);
    }
    let cmp = |a: &usize, b: &usize| best[*a].0.total_cmp(&best[*b].0).then(a.cmp(b));
    if kk < order.len() {
        order.select_nth_unstable_by(kk - 1, cmp);
        order.truncate(kk);
    }
    order.sort_by(cmp);
    let top: Vec<(f64, usize, usize)> = order.iter().map(|&s| (best[s].0, s, best[s].1)).collect();
    let s0 = top[0].1;
    let half = p.match_window / 2;
    let second = (0..nr).filter(|&s| s + half < s0 || s > s0 + half).map(|s| best[s].0).fold(f64::INFINITY, f64::min);
    (top, second)
}

/// A query's search result: the cheapest starts (cost, start, velocity) and the second-best cost.
pub type Found = (Vec<(f64, usize, usize)>, f64);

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
    grid: Option<&mut Grid>,
) -> Output {
    let qn = Descriptors { dim: q.dim, data: patch_normalise(&q.data, h, w, p.patch) };
    let rn = Descriptors { dim: r.dim, data: patch_normalise(&r.data, h, w, p.patch) };
    let (nq, nr) = (q.len(), r.len());
    let c = p.ds / 2;
    let mut raw: Vec<Option<Found>> = vec![None; nq];
    let mut gmin = f64::INFINITY;
    let mut grid_raw: Vec<(usize, usize, f32)> = Vec::new();
    for b0 in (0..nq).step_by(BLOCK_Q) {
        let b1 = (b0 + BLOCK_Q).min(nq);
        // columns needed: every query whose window overlaps a query of this block
        let (c0, c1) = (b0.saturating_sub(c), (b1 + p.ds - c).min(nq));
        let d = difference_rows(&qn, &rn, c0, c1);
        let enh: Vec<Vec<f32>> = d.par_chunks(nr).map(|col| enhance_column(col, p.enhance_window)).collect();
        gmin = enh.iter().flatten().fold(gmin, |m, &v| m.min(v as f64));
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
    let shift = -gmin;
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
            let score = if second.is_infinite() {
                0.0
            } else if second > 0.0 {
                best / second
            } else {
                1.0
            };
            let candidates = top.iter().map(|&(_, s, v)| (s + c * v / 100).min(nr - 1)).collect();
            Some(QueryMatch { candidates, confidence: 1.0 - score })
        })
        .collect();
    Output { matches, min_enhanced: gmin }
}
