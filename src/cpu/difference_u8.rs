//! SeqSLAM's difference matrix on frames quantised to bytes: the CPU kernel of the opt-in
//! `seqslam --quantise` (on the GPU backend, SeqSLAM runs `shaders/difference.wgsl`'s f32
//! kernel on the [`dequantise`]d values instead: its sums of `|a − b|` ≤ 255/16 are exact up
//! to 65 793 values a row, but it scales them by an f32 `1/dim`, so its results are within
//! f32 rounding of these, not the same bits).
//!
//! Patch-normalised values lie within ±√63 ≈ ±7.94 (an 8×8 patch of zero mean and unit
//! standard deviation), so [`quantise`] rounds them to multiples of [`STEP`] = 1/16 and
//! stores `16·v + 128` in a byte (saturating at −8 and 127/16). Then `Σ|a − b|` over a pair
//! is an integer sum that `vpsadbw` takes 32 bytes at a time (one instruction for 32 values,
//! against a `max` and an `add` for 8 in the f32 kernel of [`super::difference`]).
//!
//! The result `[nq, nr]` is `(S · 1/16) / dim` rounded once to f32, `S` the exact integer
//! sum: the same bits as [`super::difference::matrix`] of the dequantised frames (for
//! `dim` ≤ 131 072 every partial sum of multiples of 1/16 that kernel forms is exact in
//! f32, and it divides in f64 the same way), so every path here, and the CPU's f32 kernels
//! on [`dequantise`]d values, agree bit for bit (the tests check it). What
//! quantising changes is the input: each value moves by at most 1/32.
//!
//! Paths: AVX2 register blocks of 3 × 3 pairs over whole rows (also on AVX-512 CPUs:
//! there is no AVX-512BW copy yet), or a plain loop; reference tiles as in
//! [`super::difference`].

use super::difference::tiled;
use super::gemm::Isa;

/// The quantisation step: values are stored as multiples of 1/16.
pub const STEP: f32 = 1.0 / 16.0;
/// Rows longer than this would overflow the f32 kernels' exact sums.
pub const MAX_DIM: usize = 1 << 17;

/// `x` rounded to the nearest multiple of [`STEP`] (halves away from zero), clamped to
/// −8 ..= 127/16, stored offset by 128: `round(16·x) + 128`.
pub fn quantise(x: &[f32]) -> Vec<u8> {
    x.iter().map(|&v| ((v / STEP).round().clamp(-128.0, 127.0) + 128.0) as u8).collect()
}

/// The values [`quantise`] stored: `(k − 128) · STEP`.
pub fn dequantise(k: &[u8]) -> Vec<f32> {
    k.iter().map(|&k| (k as f32 - 128.0) * STEP).collect()
}

/// The mean absolute difference of two quantised rows, in values (`Σ|a − b| · STEP / dim`).
pub fn mean_abs_diff(a: &[u8], b: &[u8]) -> f32 {
    finish(sad(a, b), a.len())
}

/// `Σ|a − b|` (exact: rows are at most [`MAX_DIM`] long, so u32 holds it). Written so that
/// LLVM turns it into `psadbw` even on baseline x86-64.
fn sad(a: &[u8], b: &[u8]) -> u64 {
    a.iter().zip(b).map(|(&x, &y)| (x as i32 - y as i32).unsigned_abs()).sum::<u32>() as u64
}

fn finish(sum: u64, dim: usize) -> f32 {
    ((sum as f64 * STEP as f64) / dim.max(1) as f64) as f32
}

/// The difference matrix `[nq, nr]`, query-major, of quantised `q: [nq, dim]` against
/// `r: [nr, dim]` on the fastest path this CPU has (the sgemm's [`super::gemm::active_isa`]).
pub fn matrix(q: &[u8], r: &[u8], dim: usize) -> Vec<f32> {
    matrix_isa(super::gemm::active_isa(), q, r, dim)
}

/// [`matrix`] on the path `isa` (AVX-512 runs the AVX2 kernel).
///
/// # Panics
/// If this CPU cannot run `isa`, `dim` is 0 or above [`MAX_DIM`], or a slice is not whole rows.
pub fn matrix_isa(isa: Isa, q: &[u8], r: &[u8], dim: usize) -> Vec<f32> {
    assert!(
        dim > 0 && dim <= MAX_DIM && q.len().is_multiple_of(dim) && r.len().is_multiple_of(dim),
        "quantised difference matrix: rows of {dim} values (at most {MAX_DIM})"
    );
    assert!(isa.is_available(), "quantised difference matrix: this CPU cannot run the {} path", isa.describe());
    let (nq, nr) = (q.len() / dim, r.len() / dim);
    tiled(nq, nr, |(r0, r1), d| {
        let r = &r[r0 * dim..r1 * dim];
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the path was checked to exist on this CPU; the kernel reads whole rows only
            Isa::Avx2 | Isa::Avx512 => unsafe { simd::tile_avx2(q, r, dim, d) },
            _ => {
                for (i, row) in d.chunks_mut(r1 - r0).enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        *v = mean_abs_diff(&q[i * dim..][..dim], &r[j * dim..][..dim]);
                    }
                }
            }
        }
    })
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{finish, sad};
    use std::arch::x86_64::*;

    /// Register block: queries × references (9 accumulators, 3 query rows and a reference
    /// in 13 of the 16 registers).
    const QB: usize = 3;
    const RB: usize = 3;

    /// `Σ|q_i − r_j|` for `QN` ≤ [`QB`] queries × `RN` ≤ [`RB`] references over the rows'
    /// first `chunks` 32-byte chunks.
    ///
    /// # Safety
    /// - The CPU must have AVX2.
    /// - `q` must be valid for reading `QN` rows `dim` bytes apart, the first `32·chunks` bytes
    ///   of each (at least `(QN − 1)·dim + 32·chunks` bytes), and `r` likewise for `RN` rows.
    ///
    /// No alignment is needed: every load is unaligned (`loadu`).
    #[allow(clippy::needless_range_loop)] // index loops keep the accumulators in registers
    #[target_feature(enable = "avx2")]
    unsafe fn block<const QN: usize, const RN: usize>(
        q: *const u8,
        r: *const u8,
        dim: usize,
        chunks: usize,
    ) -> [[u64; RN]; QN] {
        let mut acc = [[_mm256_setzero_si256(); RN]; QN];
        for c in 0..chunks {
            let o = c * 32;
            let mut qv = [_mm256_setzero_si256(); QN];
            for (i, v) in qv.iter_mut().enumerate() {
                *v = _mm256_loadu_si256(q.add(i * dim + o) as *const __m256i);
            }
            for j in 0..RN {
                let rv = _mm256_loadu_si256(r.add(j * dim + o) as *const __m256i);
                for i in 0..QN {
                    acc[i][j] = _mm256_add_epi64(acc[i][j], _mm256_sad_epu8(qv[i], rv));
                }
            }
        }
        let mut sums = [[0u64; RN]; QN];
        for i in 0..QN {
            for j in 0..RN {
                let mut lanes = [0u64; 4];
                _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, acc[i][j]);
                sums[i][j] = lanes.iter().sum();
            }
        }
        sums
    }

    /// The AVX2 tile: `d[i·nr + j] = mean |q_i − r_j|` for `q: [nq, dim]`, `r: [nr, dim]`.
    ///
    /// # Safety
    /// The CPU must have AVX2. That is the whole contract: `nq` and `nr` are `q.len() / dim`
    /// and `r.len() / dim`, so the raw loads (the first `dim / 32 · 32` bytes of each whole
    /// row) stay inside `q` and `r`, and `d` is indexed with bounds checks.
    ///
    /// # Panics
    /// If `dim` is 0 or `d` holds fewer than `nq · nr` values.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn tile_avx2(q: &[u8], r: &[u8], dim: usize, d: &mut [f32]) {
        let (nq, nr) = (q.len() / dim, r.len() / dim);
        let (chunks, body) = (dim / 32, dim / 32 * 32);
        for i0 in (0..nq).step_by(QB) {
            for j0 in (0..nr).step_by(RB) {
                let (qp, rp) = (q.as_ptr().add(i0 * dim), r.as_ptr().add(j0 * dim));
                let mut put = |i: usize, j: usize, s: u64| {
                    let (a, b) = (&q[(i0 + i) * dim..][..dim], &r[(j0 + j) * dim..][..dim]);
                    d[(i0 + i) * nr + j0 + j] = finish(s + sad(&a[body..], &b[body..]), dim);
                };
                macro_rules! go {
                    ($($qn:literal),*; $rns:tt) => {
                        match (nq - i0).min(QB) { $($qn => go!(@r $qn; $rns),)* _ => unreachable!() }
                    };
                    (@r $qn:literal; [$($rn:literal),*]) => {
                        match (nr - j0).min(RB) {
                            $($rn => {
                                for (i, row) in block::<$qn, $rn>(qp, rp, dim, chunks).iter().enumerate() {
                                    for (j, &s) in row.iter().enumerate() {
                                        put(i, j, s);
                                    }
                                }
                            })*
                            _ => unreachable!(),
                        }
                    };
                }
                go!(1, 2, 3; [1, 2, 3]);
            }
        }
    }
}
