//! Row-wise softmax cross-entropy on the CPU over logits `[N, M]`, one rayon task per row.
//!
//! Row i's loss is `log Σ_j exp(x_ij − max_i) + mean_{p ∈ P_i} (max_i − x_ip)` over the
//! columns j it includes ([`CeGeom::included`]) and its positives `P_i`: the max is
//! subtracted before `exp`, so any finite logits are safe, and `max − x_p` is formed
//! before anything is added to it, so large logits keep their precision. Sums are f64, the
//! rows' losses added in row order: the result does not depend on the thread count.

use crate::shape::CeGeom;
use rayon::prelude::*;

/// `(max, Σ exp(x − max))` over the columns row `i` includes, in f64.
fn row_stats(g: &CeGeom, i: usize, row: &[f32]) -> (f64, f64) {
    let incl = || row.iter().enumerate().filter(move |(j, _)| g.included(i, *j)).map(|(_, &v)| v as f64);
    let max = incl().fold(f64::NEG_INFINITY, f64::max);
    (max, incl().map(|v| (v - max).exp()).sum())
}

/// The mean over counted rows of `−mean_{p ∈ P_i} log softmax(row i)[p]` → a scalar;
/// logits: `[N, M]` as rows of `g.m`.
pub fn forward(logits: &[f32], g: &CeGeom) -> f32 {
    let losses: Vec<f64> = logits
        .par_chunks(g.m)
        .enumerate()
        .map(|(i, row)| {
            let pos = g.positives(i);
            if pos.is_empty() {
                return 0.0;
            }
            let (max, sum) = row_stats(g, i, row);
            sum.ln() + pos.iter().map(|&p| max - row[p] as f64).sum::<f64>() / pos.len() as f64
        })
        .collect();
    (losses.iter().sum::<f64>() / g.counted as f64) as f32
}

/// Gradient of [`forward`] with respect to the logits, times the upstream scalar `up`:
/// `up·(softmax_ij − [j ∈ P_i]/|P_i|)/counted` on included entries of counted rows, 0 on
/// excluded entries and on rows without positives. `[N, M]`.
pub fn backward(logits: &[f32], g: &CeGeom, up: f32) -> Vec<f32> {
    let mut dx = super::pool::take(logits.len());
    let k = up as f64 / g.counted as f64;
    dx.par_chunks_mut(g.m).zip(logits.par_chunks(g.m)).enumerate().for_each(|(i, (dx, row))| {
        let pos = g.positives(i);
        if pos.is_empty() {
            dx.fill(0.0);
            return;
        }
        let (max, sum) = row_stats(g, i, row);
        let share = 1.0 / pos.len() as f64;
        let term = |j: usize, onehot: f64| (k * ((row[j] as f64 - max).exp() / sum - onehot)) as f32;
        for (j, dx) in dx.iter_mut().enumerate() {
            *dx = if g.included(i, j) { term(j, 0.0) } else { 0.0 };
        }
        // positives are distinct and included (checked by `CeGeom`): overwrite, O(M + |P_i|)
        for &p in pos {
            dx[p] = term(p, share);
        }
    });
    dx
}
