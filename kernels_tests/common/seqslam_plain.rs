//! SeqSLAM written from OpenSeqSLAM's definition (Milford & Wyeth 2012; Sünderhauf et al.'s
//! OpenSeqSLAM), the reference the optimised `loopgan::place::seqslam` is held to. It shares no
//! code with it: its own patch normalisation, the difference matrix as one mean of `|q − r|` per
//! pair in f64, the enhancement as a mean and standard deviation over each cell's window, the
//! matrix shifted to a minimum of 0 before the search, and every trajectory summed from its
//! cells, one after the other. One thread, no blocking, no prefix sums: slow and plain.
//!
//! The trajectory search ([`search`]) sums each trajectory's cells in f64 in query order, as
//! the optimised search does, so the two give the same bits; the whole pipeline must give the
//! same candidates, with confidences within f32 roundings (the optimised difference matrix is
//! f32 and sums `2·max(a, b) − a − b`, and adds the shift after the search).

#![allow(dead_code)]

use loopgan::place::distance::Grid;
use loopgan::place::metrics::QueryMatch;
use loopgan::place::seqslam::Params;
use loopgan::place::Descriptors;

/// Patch normalisation of one `h × w` frame: each `patch × patch` cell (the last row and column
/// of cells smaller when the side is not a multiple) to zero mean and unit standard deviation
/// (divided by the cell's count); a constant cell becomes 0.
fn normalise_frame(img: &[f32], h: usize, w: usize, patch: usize) -> Vec<f64> {
    let mut out = vec![0.0f64; h * w];
    let mut y0 = 0;
    while y0 < h {
        let mut x0 = 0;
        while x0 < w {
            let (y1, x1) = ((y0 + patch).min(h), (x0 + patch).min(w));
            let mut cell = Vec::new();
            for y in y0..y1 {
                for x in x0..x1 {
                    cell.push((y * w + x, img[y * w + x] as f64));
                }
            }
            let n = cell.len() as f64;
            let mean = cell.iter().map(|c| c.1).sum::<f64>() / n;
            let sd = (cell.iter().map(|c| (c.1 - mean) * (c.1 - mean)).sum::<f64>() / n).sqrt();
            for (i, v) in cell {
                // the optimised normalisation rounds to f32; so does this, for the same inputs
                out[i] = if sd > 0.0 { ((v - mean) / sd) as f32 as f64 } else { 0.0 };
            }
            x0 += patch;
        }
        y0 += patch;
    }
    out
}

/// The difference matrix `D[q][r]`: the mean absolute difference of the patch-normalised frames.
fn difference_matrix(q: &[Vec<f64>], r: &[Vec<f64>]) -> Vec<Vec<f64>> {
    q.iter()
        .map(|a| {
            r.iter().map(|b| a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len().max(1) as f64).collect()
        })
        .collect()
}

/// Local contrast enhancement of one query's column `d: [Nr]` along the reference axis: each
/// cell minus the mean of the cells within ± window/2 of it, over their standard deviation
/// (n − 1 divisor; a window of one cell or σ = 0 gives 0).
fn enhance(d: &[f64], window: usize) -> Vec<f64> {
    let half = window / 2;
    (0..d.len())
        .map(|i| {
            let win = &d[i.saturating_sub(half)..(i + half + 1).min(d.len())];
            let n = win.len() as f64;
            if win.len() < 2 {
                return 0.0;
            }
            let mean = win.iter().sum::<f64>() / n;
            let sd = (win.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0)).sqrt();
            if sd > 0.0 {
                (d[i] - mean) / sd
            } else {
                0.0
            }
        })
        .collect()
}

/// The cost of the trajectory that starts at reference `s` with velocity `v` (hundredths of a
/// reference per query) over the columns `cols` (one per query of the trajectory): the sum of
/// `cols[k][s + ⌊k·v/100⌋]`, or `None` when it leaves the references.
fn trajectory(cols: &[&[f32]], s: usize, v: usize) -> Option<f64> {
    let mut cost = 0.0f64;
    for (k, col) in cols.iter().enumerate() {
        cost += *col.get(s + k * v / 100)? as f64;
    }
    Some(cost)
}

/// One query's trajectory search over enhanced columns `cols` (ds + 1 of them, `[Nr]` each):
/// each start's cheapest velocity (the first of `p.velocities` on a tie), the `p.k` cheapest
/// starts as (cost, start, velocity), cheapest first and the lower start first on a tie, and
/// the cheapest cost of the starts outside ± match_window/2 of the best (∞ if none).
pub fn search(cols: &[&[f32]], p: &Params) -> Found {
    let nr = cols[0].len();
    let mut starts: Vec<(f64, usize, usize)> = Vec::new();
    for s in 0..nr {
        let mut best: Option<(f64, usize)> = None;
        for &v in &p.velocities {
            if let Some(c) = trajectory(cols, s, v) {
                if best.is_none_or(|b| c < b.0) {
                    best = Some((c, v));
                }
            }
        }
        if let Some((c, v)) = best {
            starts.push((c, s, v));
        }
    }
    if starts.is_empty() {
        return (Vec::new(), f64::INFINITY);
    }
    let mut sorted = starts.clone();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    sorted.truncate(p.k.max(1));
    let (s0, half) = (sorted[0].1, p.match_window / 2);
    let second = starts.iter().filter(|t| t.1.abs_diff(s0) > half).map(|t| t.0).fold(f64::INFINITY, f64::min);
    (sorted, second)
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

/// SeqSLAM of grey frames `q: [Nq, H·W]` against `r: [Nr, H·W]` (frames of `h × w`). With
/// `grid`, also fills that subsample of the shifted, enhanced difference matrix.
pub fn seqslam(
    q: &Descriptors,
    r: &Descriptors,
    (h, w): (usize, usize),
    p: &Params,
    grid: Option<&mut Grid>,
) -> Output {
    let norm =
        |d: &Descriptors| -> Vec<Vec<f64>> { (0..d.len()).map(|i| normalise_frame(d.row(i), h, w, p.patch)).collect() };
    let (qn, rn) = (norm(q), norm(r));
    let (nq, nr) = (qn.len(), rn.len());
    // enhanced columns, rounded to f32 as the optimised matrix is stored
    let enhanced: Vec<Vec<f32>> = difference_matrix(&qn, &rn)
        .iter()
        .map(|col| enhance(&col.iter().map(|&v| v as f32 as f64).collect::<Vec<_>>(), p.enhance_window))
        .map(|col| col.into_iter().map(|v| v as f32).collect())
        .collect();
    let min = enhanced.iter().flatten().fold(f64::INFINITY, |m, &v| m.min(v as f64));
    let shifted: Vec<Vec<f32>> =
        enhanced.iter().map(|col| col.iter().map(|&v| (v as f64 - min) as f32).collect()).collect();
    if let Some(g) = grid {
        let nc = g.references.len();
        for (row, &qi) in g.queries.iter().enumerate() {
            for (col, &ri) in g.references.iter().enumerate() {
                g.values[row * nc + col] = shifted[qi][ri];
            }
        }
    }
    let c = p.ds / 2;
    let matches = (0..nq)
        .map(|qi| {
            // a trajectory centred on the query: queries qi − ds/2 ..= qi − ds/2 + ds
            if qi < c || qi - c + p.ds >= nq {
                return None;
            }
            let cols: Vec<&[f32]> = (0..=p.ds).map(|k| shifted[qi - c + k].as_slice()).collect();
            let (top, second) = search(&cols, p);
            let best = top.first()?.0;
            let score = if second.is_infinite() {
                0.0
            } else if second > 0.0 {
                best / second
            } else {
                1.0
            };
            // each candidate is the reference its trajectory passes at the query
            let candidates = top.iter().map(|&(_, s, v)| (s + c * v / 100).min(nr - 1)).collect();
            Some(QueryMatch { candidates, confidence: 1.0 - score })
        })
        .collect();
    Output { matches, min_enhanced: min }
}
