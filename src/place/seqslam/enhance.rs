//! SeqSLAM's local contrast enhancement (step 3) of one query's column of a difference
//! or distance matrix, along the reference axis.

use crate::cpu;
use rayon::prelude::*;

/// Contrast enhancement of one query's column `d: [Nr]` along the reference axis
/// (before the global shift). A window with σ = 0 gives 0.
///
/// Each cell's window sums Σd and Σd² are taken in f64 over its window in order (no
/// running prefix sums along the column: the cells are independent, so the unclipped
/// interior runs as vector code, `enhance_interior`; the work is O(window) a cell, fine for
/// OpenSeqSLAM's R = 10); μ and σ² in f64, then `(d − μ) / σ` in f32, which the result is
/// rounded to anyway (f32 division and square root run at twice the lanes and several times
/// the rate of f64's). Where σ² is positive but outside f32's normal range (σ below ~1e-19 or
/// above ~1e19), the cell is taken in f64.
pub fn enhance_column(d: &[f32], window: usize) -> Vec<f32> {
    enhance_column_split(d, window, d.len() >= PARALLEL_CELLS && rayon::current_thread_index().is_none())
}

/// Cells from which [`enhance_column`] splits one column across threads.
const PARALLEL_CELLS: usize = 1 << 17;

/// [`enhance_column`] with the column's interior split across threads (`split`) or not: the same bits.
#[doc(hidden)]
pub fn enhance_column_split(d: &[f32], window: usize, split: bool) -> Vec<f32> {
    let n = d.len();
    let half = window / 2;
    // cell i's window, sums and size
    let sums = |i: usize| {
        let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
        let (s1, s2) = window_sums(&d[a..b]);
        (s1, s2, (b - a) as f64)
    };
    let mut exact = false;
    let mut edge = |i: usize| {
        let (s1, s2, m) = sums(i);
        let (z, flag) = z_score(d[i], s1, s2, m);
        exact |= flag;
        z
    };
    // the cells whose windows are not clipped all have 2·half + 1 cells
    let (lo, hi) = (half.min(n), n.saturating_sub(half).max(half.min(n)));
    let mut out: Vec<f32> = Vec::with_capacity(n);
    out.extend((0..lo).map(&mut edge));
    out.resize(hi, 0.0);
    let interior = if split {
        // a lone column of a long map (`loopgan match`): its cells on every core, in whole
        // 64-cell chunks so each cell is summed as unsplit
        let per = ((hi - lo).div_ceil(rayon::current_num_threads().max(1)).div_ceil(64) * 64).max(64);
        out[lo..hi]
            .par_chunks_mut(per)
            .enumerate()
            .map(|(i, o)| enhance_interior(&d[i * per..], half, o))
            .reduce(|| false, |a, b| a | b)
    } else {
        enhance_interior(d, half, &mut out[lo..hi])
    };
    out.extend((hi..n).map(&mut edge));
    if exact || interior {
        for (i, o) in out.iter_mut().enumerate() {
            let (s1, s2, m) = sums(i);
            if z_score(d[i], s1, s2, m).1 {
                *o = z_exact(d[i], s1, s2, m);
            }
        }
    }
    out
}

/// Σx and Σx² of `x` in f64, in order.
#[inline(always)]
fn window_sums(x: &[f32]) -> (f64, f64) {
    x.iter().fold((0.0f64, 0.0f64), |(s1, s2), &v| (s1 + v as f64, s2 + v as f64 * v as f64))
}

/// The enhanced value of `x` in a window of `m` cells with sums `s1`, `s2` (f64), and whether
/// it needs [`z_exact`] instead: σ² > 0 outside f32's normal range (its f32 square root would
/// be 0, ∞ or short of bits).
#[inline(always)]
fn z_score(x: f32, s1: f64, s2: f64, m: f64) -> (f32, bool) {
    let (mean, var) = moments(s1, s2, m);
    let sd = (var as f32).sqrt();
    let z = ((x as f64 - mean) as f32) / sd;
    // `&` and `|`, not `&&`: no branches, so the caller's lanes stay one vector
    let fits = (var >= f32::MIN_POSITIVE as f64) & (var <= f32::MAX as f64);
    (if sd > 0.0 { z } else { 0.0 }, (var > 0.0) & !fits)
}

/// [`z_score`]'s value in f64, for the cells it flags.
fn z_exact(x: f32, s1: f64, s2: f64, m: f64) -> f32 {
    let (mean, var) = moments(s1, s2, m);
    ((x as f64 - mean) / var.sqrt()) as f32
}

/// μ and σ² (the n − 1 divisor; 0 for one cell) of a window of `m` cells from its sums.
#[inline(always)]
fn moments(s1: f64, s2: f64, m: f64) -> (f64, f64) {
    let mean = s1 * (1.0 / m);
    let var = if m > 1.0 { (s2 - m * mean * mean).max(0.0) * (1.0 / (m - 1.0)) } else { 0.0 };
    (mean, var)
}

cpu::simd::multiversion! {
    /// The cells `half .. half + out.len()` of [`enhance_column`], whose windows are not
    /// clipped (all `2·half + 1` wide), eight at a time (each cell's sums in its own lane, in
    /// the window's order: the scalar bits); true if some cell needs its f64 value.
    fn enhance_interior / enhance_interior_on(d: &[f32], half: usize, out: &mut [f32]) -> bool {
        // the sums eight cells at a time in registers, then the chunk's z-scores in one loop
        // (which the compiler vectorises; written per lane, the selects became branches)
        const L: usize = 8;
        const CHUNK: usize = 64;
        let w = 2 * half + 1;
        let m = w as f64;
        let mut bad = 0u32;
        let (mut s1, mut s2) = ([0.0f64; CHUNK], [0.0f64; CHUNK]);
        for c0 in (0..out.len()).step_by(CHUNK) {
            let len = CHUNK.min(out.len() - c0);
            let whole = len / L * L;
            for c in (0..whole).step_by(L) {
                // cell half + c0 + c + l's window starts at c0 + c + l
                let (mut a1, mut a2) = ([0.0f64; L], [0.0f64; L]);
                for t in 0..w {
                    let x = &d[c0 + c + t..][..L];
                    for l in 0..L {
                        let v = x[l] as f64;
                        a1[l] += v;
                        a2[l] += v * v;
                    }
                }
                s1[c..c + L].copy_from_slice(&a1);
                s2[c..c + L].copy_from_slice(&a2);
            }
            for j in whole..len {
                (s1[j], s2[j]) = window_sums(&d[c0 + j..][..w]);
            }
            let (o, x) = (&mut out[c0..c0 + len], &d[half + c0..][..len]);
            for j in 0..len {
                let (z, flag) = z_score(x[j], s1[j], s2[j], m);
                o[j] = z;
                bad |= flag as u32;
            }
        }
        bad != 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// Splitting one column across threads gives the same bits, on lengths that split into
    /// uneven parts and with cells that take the exact f64 path (a constant stretch: σ = 0).
    #[test]
    fn a_split_column_is_the_column() {
        for (n, window) in [(300_007, 10), (1_000, 10), (129, 4), (70, 30)] {
            let mut d = values(n, 3);
            d[n / 2..n / 2 + 40.min(n / 2)].fill(0.5);
            // 7 threads: uneven parts whatever the machine's core count
            let pool = rayon::ThreadPoolBuilder::new().num_threads(7).build().unwrap();
            let split = pool.install(|| enhance_column_split(&d, window, true));
            assert_eq!(bits(&split), bits(&enhance_column_split(&d, window, false)), "{n}");
        }
    }

    /// Every compiled copy of the enhancement's interior gives the scalar copy's bits and
    /// flags (the `multiversion!` promise), at lengths below, at and past the vector widths.
    #[test]
    fn every_isa_copy_of_the_interior_gives_the_same_bits() {
        for len in LENGTHS {
            let d = values(len + 10, 9);
            let run_enhance = |isa: Isa| {
                let mut out = vec![f32::NAN; len];
                let flagged = enhance_interior_on(isa, &d, 5, &mut out);
                (bits(&out), flagged)
            };
            let enhanced = run_enhance(Isa::Scalar);
            for isa in Isa::available() {
                assert_eq!(run_enhance(isa), enhanced, "{}: len {len}", isa.describe());
            }
        }
    }
}
