//! Row-wise softmax cross-entropy on the CPU over logits `[N, M]`, one rayon task per row.
//!
//! Row i's loss is `log Σ_j exp(x_ij − max_i) + mean_{p ∈ P_i} (max_i − x_ip)` over the
//! columns j it includes ([`CeGeom::included`]) and its positives `P_i`: the max is
//! subtracted before `exp`, so any finite logits are safe, and `max − x_p` is formed
//! before anything is added to it, so large logits keep their precision. Sums are f64, the
//! rows' losses added in row order: the result does not depend on the thread count.

use crate::error::{shape_err, Result};
use crate::shape::{rows, F32_EXACT};
use rayon::prelude::*;

/// The positives of each row of a softmax cross-entropy's logits `[N, M]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Targets {
    /// One target column per row, `[N]` indices below M: cross-entropy with class indices
    /// (InfoNCE: row i of `a·bᵀ` has its positive at column i).
    Index(Vec<usize>),
    /// A set of positive columns per row (supervised contrastive, SupCon's `L_out`): row i's
    /// loss is the mean over its set of `−log softmax(row i)[p]`. A row with an empty set
    /// (an anchor whose label no other sample has) is left out of the mean.
    Sets(Vec<Vec<usize>>),
}

/// A row-wise softmax cross-entropy: the targets and which logits are left out.
///
/// Entries are left out by rule (`exclude_self`, `excluded`), not by −∞ or huge negative
/// logits: the kernels never see an extreme value (WGSL does not promise IEEE behaviour for
/// infinities), a left-out entry's gradient is exactly 0, and the rule is checked on the host
/// (a positive on a left-out entry is an error, where a −∞ logit would silently give an
/// infinite loss).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SoftmaxCrossEntropy {
    pub targets: Targets,
    /// Leave column i out of row i's softmax (for i < M): InfoNCE or NT-Xent over one batch
    /// against itself, where a sample's similarity to itself is no candidate.
    pub exclude_self: bool,
    /// Columns left out of each row's softmax, one set per row (None: none): pairs that are
    /// neither positive nor negative, such as frames just outside a place's window.
    pub excluded: Option<Vec<Vec<usize>>>,
}

impl SoftmaxCrossEntropy {
    /// One target column per row, nothing excluded.
    pub fn index(targets: Vec<usize>) -> Self {
        SoftmaxCrossEntropy { targets: Targets::Index(targets), exclude_self: false, excluded: None }
    }

    /// A set of positive columns per row, nothing excluded.
    pub fn sets(sets: Vec<Vec<usize>>) -> Self {
        SoftmaxCrossEntropy { targets: Targets::Sets(sets), exclude_self: false, excluded: None }
    }

    /// The same with column i left out of row i.
    pub fn excluding_self(self) -> Self {
        SoftmaxCrossEntropy { exclude_self: true, ..self }
    }

    /// The same with the columns of `sets[i]` left out of row i (`[N]` sets).
    pub fn excluding(self, sets: Vec<Vec<usize>>) -> Self {
        SoftmaxCrossEntropy { excluded: Some(sets), ..self }
    }

    /// Checks the targets against `logits: [N, M]` and lays them out row by row.
    pub fn geom(&self, op: &'static str, logits: &[usize]) -> Result<CeGeom> {
        let (n, m) = rows(op, "logits", logits)?;
        let sets: Vec<&[usize]> = match &self.targets {
            Targets::Index(t) => t.chunks(1).collect(),
            Targets::Sets(s) => s.iter().map(|s| s.as_slice()).collect(),
        };
        if sets.len() != n {
            let kind = if matches!(self.targets, Targets::Index(_)) { "indices" } else { "positive sets" };
            return shape_err(
                op,
                format!("targets must be [{n}] (one per row of logits {logits:?}), got {} {kind}", sets.len()),
            );
        }
        if m >= F32_EXACT {
            return shape_err(op, format!("logits {logits:?} have more than 2^24 columns"));
        }
        let (ex_offsets, ex_cols) = match &self.excluded {
            None => (vec![0; n + 1], Vec::new()),
            Some(ex) => {
                if ex.len() != n {
                    return shape_err(
                        op,
                        format!("excluded must be [{n}] sets (one per row of logits {logits:?}), got {}", ex.len()),
                    );
                }
                let (mut offsets, mut cols) = (vec![0], Vec::new());
                for (i, set) in ex.iter().enumerate() {
                    let mut set = set.clone();
                    set.sort_unstable();
                    if let Some(&c) = set.last().filter(|&&c| c >= m) {
                        return shape_err(
                            op,
                            format!(
                                "excluded column {c} of row {i} is out of range for logits {logits:?} (columns 0..{m})"
                            ),
                        );
                    }
                    if let Some(w) = set.windows(2).find(|w| w[0] == w[1]) {
                        return shape_err(op, format!("column {} appears twice in the excluded set of row {i}", w[0]));
                    }
                    cols.extend(set);
                    offsets.push(cols.len());
                }
                (offsets, cols)
            }
        };
        let left_out = |i: usize, c: usize| ex_cols[ex_offsets[i]..ex_offsets[i + 1]].binary_search(&c).is_ok();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut cols = Vec::new();
        offsets.push(0);
        for (i, set) in sets.iter().enumerate() {
            for (k, &c) in set.iter().enumerate() {
                if c >= m {
                    return shape_err(
                        op,
                        format!("target {c} of row {i} is out of range for logits {logits:?} (columns 0..{m})"),
                    );
                }
                if self.exclude_self && c == i {
                    return shape_err(
                        op,
                        format!("target {c} of row {i} is the excluded self-pair (exclude_self leaves column i out of row i)"),
                    );
                }
                if left_out(i, c) {
                    return shape_err(op, format!("target {c} of row {i} is in the row's excluded set"));
                }
                if set[..k].contains(&c) {
                    return shape_err(op, format!("target {c} appears twice in the positives of row {i}"));
                }
            }
            cols.extend_from_slice(set);
            offsets.push(cols.len());
        }
        let counted = sets.iter().filter(|s| !s.is_empty()).count();
        if counted == 0 {
            return shape_err(op, "no row has a positive, so the mean over rows is empty");
        }
        if cols.len() >= F32_EXACT {
            return shape_err(op, format!("{} positives are more than 2^24", cols.len()));
        }
        Ok(CeGeom { n, m, offsets, cols, exclude_self: self.exclude_self, ex_offsets, ex_cols, counted })
    }
}

/// The checked layout of a [`SoftmaxCrossEntropy`] over logits `[n, m]`: row i's positives
/// are `cols[offsets[i]..offsets[i + 1]]` (distinct, below m, never an excluded entry), its
/// left-out columns `ex_cols[ex_offsets[i]..ex_offsets[i + 1]]` (sorted, distinct, below m).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CeGeom {
    pub n: usize,
    pub m: usize,
    /// `[n + 1]`, non-decreasing, from 0 to `cols.len()`.
    pub offsets: Vec<usize>,
    pub cols: Vec<usize>,
    pub exclude_self: bool,
    /// `[n + 1]`, non-decreasing, from 0 to `ex_cols.len()` (all 0: no sets).
    pub ex_offsets: Vec<usize>,
    pub ex_cols: Vec<usize>,
    /// Rows with at least one positive: the loss is the mean over them.
    pub counted: usize,
}

impl CeGeom {
    /// Row i's positive columns.
    pub fn positives(&self, i: usize) -> &[usize] {
        &self.cols[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Row i's left-out columns beside the self-pair (sorted).
    pub fn excluded(&self, i: usize) -> &[usize] {
        &self.ex_cols[self.ex_offsets[i]..self.ex_offsets[i + 1]]
    }

    /// Whether entry (i, j) takes part in row i's softmax.
    pub fn included(&self, i: usize, j: usize) -> bool {
        !(self.exclude_self && i == j) && self.excluded(i).binary_search(&j).is_err()
    }

    /// Row-major `[n, m]` flags, 1 where an entry takes part and 0 where a set leaves it out
    /// (the self-pair aside), for kernels that read the sets as a mask; None without sets.
    pub fn keep_mask(&self) -> Option<Vec<f32>> {
        if self.ex_cols.is_empty() {
            return None;
        }
        let mut keep = vec![1.0; self.n * self.m];
        for i in 0..self.n {
            for &c in self.excluded(i) {
                keep[i * self.m + c] = 0.0;
            }
        }
        Some(keep)
    }
}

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
