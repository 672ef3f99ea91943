//! Sequence descriptors by concatenation (paper §III-C):
//! `f_{t−n+1:t} = [f_{t−n+1}; …; f_t]`, where for t < n − 1 the missing frames
//! repeat the first one, so every query has a sequence and every method is
//! scored over the same queries.

use super::Descriptors;

/// The frame at position `k` (0 = oldest) of the length-`n` sequence that ends at frame `t`.
pub fn frame_at(t: usize, k: usize, n: usize) -> usize {
    (t + k + 1).saturating_sub(n)
}

/// The frames of the length-`n` sequence ending at `t`, oldest first.
pub fn frames(t: usize, n: usize) -> impl Iterator<Item = usize> {
    (0..n).map(move |k| frame_at(t, k, n))
}

/// Concatenated sequence descriptors: `d: [N, F]` → `[N, n·F]`.
///
/// The distance code never builds these (it sums frame-level dot products along
/// diagonals instead, which costs the same for every n); they define what it computes.
pub fn concat(d: &Descriptors, n: usize) -> Descriptors {
    assert!(n >= 1, "sequence length 0");
    let mut data = Vec::with_capacity(d.len() * n * d.dim);
    for t in 0..d.len() {
        for f in frames(t, n) {
            data.extend_from_slice(d.row(f));
        }
    }
    Descriptors { dim: d.dim * n, data }
}

/// Squared norms of the length-`n` sequence descriptors, from the frames' squared norms `[N]`.
pub fn squared_norms(frame_sq: &[f32], n: usize) -> Vec<f32> {
    (0..frame_sq.len()).map(|t| frames(t, n).map(|f| frame_sq[f] as f64).sum::<f64>() as f32).collect()
}
