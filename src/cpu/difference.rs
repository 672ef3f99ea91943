//! SeqSLAM's mean-absolute-difference matrix on the CPU, with SIMD and cache blocking
//! (the CPU function of `shaders/difference.wgsl`).
//!
//! Two vector operations per value instead of three: `|a − b| = 2·max(a, b) − a − b`, so a
//! pair's body is `2·Σ max(q, r) − Σq − Σr`, with each row's sum taken once, and only a
//! `max` and an `add` run per value (instead of a subtraction, an absolute value and an add).
//! The maxima are exact, so each value is rounded once, when it is added. SeqSLAM's frames
//! are patch-normalised (each 8×8 patch sums to ~0), so the row sums cancel nothing there;
//! on raw data the subtraction of the row sums costs up to ~(mean value / mean difference) ×
//! the f32 rounding of a sum (4e-5 relative for 0–255 frames ±2 apart). The tests hold the
//! matrix to the f64 mean absolute difference on both kinds of data, and SeqSLAM to the
//! same matches as the straightforward implementation they keep
//! (`kernels_tests/common/seqslam_plain.rs`).
//!
//! Every pair's sum is the same arithmetic whatever path runs it: 16 partial f32 sums,
//! lane `l` adding `max(q[16c + l], r[16c + l])` for c = 0, 1, … in order; the lanes then
//! added as a tree (l + l+8, then + 4, + 2, + 1: a vector's halving reduction); each row's
//! sum the same way over its own values; the pair's `2·max − Σq − Σr` in f64, then the
//! tail (`dim % 16` values of `|q − r|`, summed in f32) and one division. The AVX-512 path
//! keeps a pair's 16 lanes in one register, the AVX2 path in two, the scalar path in an
//! array, so all three give the same bits (the tests check it) and results do not depend
//! on the thread count.
//!
//! Blocking: the references are split into tiles of [`TILE_R`] rows (about 1 MiB at
//! 64×32 frames, so a tile stays in a core's L2 cache) run in parallel. The AVX-512 path
//! takes 8 queries at a time and their values in slices of 512: a slice of the 8 queries
//! (16 KiB) and of 3 references stay in L1 while the tile's references stream past from L2,
//! in register blocks of 8 × 3 pairs whose lanes wait in memory between slices (measured
//! 1.19–1.35× as fast as three operations per value in 4 × 4 blocks over whole rows, on
//! an AVX-512 Xeon). The AVX2 path runs 2 × 2 blocks over whole rows.

use super::gemm::Isa;
use rayon::prelude::*;

/// References per parallel task.
pub const TILE_R: usize = 128;
/// Values per lane group (one AVX-512 register).
const LANES: usize = 16;

/// The 16 lanes added as a tree: lane l + lane l + 8, then + 4, + 2, + 1 (the order of a
/// vector's halving reduction; four dependent adds instead of fifteen).
fn lane_sum(lanes: &[f32; LANES]) -> f32 {
    let mut x = *lanes;
    let mut width = LANES / 2;
    while width > 0 {
        for l in 0..width {
            x[l] += x[l + width];
        }
        width /= 2;
    }
    x[0]
}

/// The sum of a row's body (its first `dim / 16 · 16` values) in the pairs' lane order.
fn row_sum(a: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    for x in a.chunks_exact(LANES) {
        for l in 0..LANES {
            acc[l] += x[l];
        }
    }
    lane_sum(&acc)
}

/// The body sums `Σ` of each row of `x: [n, dim]`.
fn row_sums(x: &[f32], dim: usize) -> Vec<f32> {
    x.par_chunks(dim).map(row_sum).collect()
}

/// The per-pair finish shared by every path, given the maxima's lane sum `max`: the body
/// `2·max − Σa − Σb` in f64, the tail, the mean.
fn finish(max: f32, (sa, sb): (f32, f32), a: &[f32], b: &[f32]) -> f32 {
    let body = a.len() / LANES * LANES;
    let tail: f32 = a[body..].iter().zip(&b[body..]).map(|(x, y)| (x - y).abs()).sum();
    let sum = 2.0 * max as f64 - sa as f64 - sb as f64 + tail as f64;
    (sum / a.len().max(1) as f64) as f32
}

/// `mean_f |a[f] − b[f]|` for one pair, the scalar path.
pub fn mean_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    pair(a, b, (row_sum(a), row_sum(b)))
}

/// [`mean_abs_diff`] given the rows' body sums.
fn pair(a: &[f32], b: &[f32], sums: (f32, f32)) -> f32 {
    let mut acc = [0.0f32; LANES];
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for l in 0..LANES {
            // `_mm512_max_ps`'s own rule (vectorises where `f32::max`, with its NaN rule, does not)
            acc[l] += if x[l] > y[l] { x[l] } else { y[l] };
        }
    }
    finish(lane_sum(&acc), sums, a, b)
}

/// The rows of one side of a tile: `x: [n, dim]` and their body sums `sums: [n]`.
#[derive(Clone, Copy)]
struct Rows<'a> {
    x: &'a [f32],
    sums: &'a [f32],
}

/// Writes `out[i·ldo + j] = mean |q_i − r_j|` for the rows `q: [nq, dim]` and `r: [nr, dim]`.
fn tile(isa: Isa, q: Rows, r: Rows, dim: usize, out: &mut [f32], ldo: usize) {
    let (nq, nr) = (q.sums.len(), r.sums.len());
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the path was checked to exist on this CPU; the kernels read whole rows only
        Isa::Avx512 => unsafe { simd::tile_avx512(q, r, dim, nq, nr, out, ldo) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above
        Isa::Avx2 => unsafe { simd::tile_avx2(q, r, dim, nq, nr, out, ldo) },
        _ => {
            for i in 0..nq {
                for j in 0..nr {
                    let (a, b) = (&q.x[i * dim..][..dim], &r.x[j * dim..][..dim]);
                    out[i * ldo + j] = pair(a, b, (q.sums[i], r.sums[j]));
                }
            }
        }
    }
}

/// The difference matrix `[nq, nr]`, query-major, of `q: [nq, dim]` against `r: [nr, dim]`
/// on the fastest path this CPU has (the sgemm's [`super::gemm::active_isa`]).
pub fn matrix(q: &[f32], r: &[f32], dim: usize) -> Vec<f32> {
    matrix_isa(super::gemm::active_isa(), q, r, dim)
}

/// [`matrix`] on the path `isa`.
///
/// # Panics
/// If this CPU cannot run `isa`, `dim` is 0 or a slice is not whole rows.
pub fn matrix_isa(isa: Isa, q: &[f32], r: &[f32], dim: usize) -> Vec<f32> {
    assert!(
        dim > 0 && q.len().is_multiple_of(dim) && r.len().is_multiple_of(dim),
        "difference matrix: rows of {dim} values"
    );
    assert!(isa.is_available(), "difference matrix: this CPU cannot run the {} path", isa.describe());
    let (nq, nr) = (q.len() / dim, r.len() / dim);
    let (sq, sr) = (row_sums(q, dim), row_sums(r, dim));
    let q = Rows { x: q, sums: &sq };
    tiled(nq, nr, |(r0, r1), d| tile(isa, q, Rows { x: &r[r0 * dim..r1 * dim], sums: &sr[r0..r1] }, dim, d, r1 - r0))
}

/// The matrix `[nq, nr]` from tiles of [`TILE_R`] references run in parallel:
/// `tile((r0, r1), d)` fills `d: [nq, r1 − r0]` (row-major), then the tiles are gathered
/// row by row.
pub(crate) fn tiled(nq: usize, nr: usize, tile: impl Fn((usize, usize), &mut [f32]) + Sync) -> Vec<f32> {
    let tiles: Vec<Vec<f32>> = (0..nr.div_ceil(TILE_R))
        .into_par_iter()
        .map(|t| {
            let (r0, r1) = (t * TILE_R, ((t + 1) * TILE_R).min(nr));
            let mut d = vec![0.0f32; nq * (r1 - r0)];
            tile((r0, r1), &mut d);
            d
        })
        .collect();
    let mut out = vec![0.0f32; nq * nr];
    out.par_chunks_mut(nr.max(1)).enumerate().for_each(|(i, row)| {
        for (t, d) in tiles.iter().enumerate() {
            let w = d.len() / nq;
            row[t * TILE_R..][..w].copy_from_slice(&d[i * w..][..w]);
        }
    });
    out
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{finish, Rows, LANES};
    use std::arch::x86_64::*;

    /// Chunks of 16 values per slice of the AVX-512 path: a panel's slice (8 queries × 2 KiB)
    /// and a register block's references stay in L1 together, so only references stream from L2.
    const SLICE: usize = 32;
    /// Queries per panel of the AVX-512 path.
    const QP: usize = 8;
    /// References per register block of the AVX-512 path.
    const RP: usize = 3;

    /// Pairs of `QB` queries × `RB` references over chunks `c0..c1`, 16 lanes each in one
    /// register, added to the partial lanes `part: [QB·RB]` (zero when `c0 = 0`).
    ///
    /// # Safety
    /// - The CPU must have AVX-512F.
    /// - `q` must be valid for reading `QB` rows `dim` apart, each from its start through
    ///   value `16·c1` (`q + i·dim + 16·c + l` for i < `QB`, c in `c0..c1`, l < 16: at least
    ///   `(QB − 1)·dim + 16·c1` values), and `r` likewise for `RB` rows.
    /// - `part` must be valid for writing `QB·RB` vectors, and when `c0 > 0` for reading them
    ///   too, initialised (the partial lanes this block's previous slice stored).
    ///
    /// No alignment is needed: every load and store is unaligned (`loadu` / `storeu`).
    #[allow(clippy::needless_range_loop)] // index loops keep the accumulators in registers
    #[target_feature(enable = "avx512f")]
    unsafe fn block512<const QB: usize, const RB: usize>(
        q: *const f32,
        r: *const f32,
        dim: usize,
        (c0, c1): (usize, usize),
        part: *mut __m512,
    ) {
        let mut acc = [[_mm512_setzero_ps(); RB]; QB];
        if c0 > 0 {
            for i in 0..QB {
                for j in 0..RB {
                    acc[i][j] = _mm512_loadu_ps(part.add(i * RB + j) as *const f32);
                }
            }
        }
        for c in c0..c1 {
            let o = c * LANES;
            let mut rv = [_mm512_setzero_ps(); RB];
            for (j, v) in rv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(r.add(j * dim + o));
            }
            for i in 0..QB {
                let qv = _mm512_loadu_ps(q.add(i * dim + o));
                for j in 0..RB {
                    acc[i][j] = _mm512_add_ps(acc[i][j], _mm512_max_ps(qv, rv[j]));
                }
            }
        }
        for i in 0..QB {
            for j in 0..RB {
                _mm512_storeu_ps(part.add(i * RB + j) as *mut f32, acc[i][j]);
            }
        }
    }

    /// The AVX-512 tile: panels of [`QP`] queries; for each, the chunks in slices of
    /// [`SLICE`], each slice over every [`RP`]-reference block of the tile, the pairs' lanes
    /// kept in `part` between slices and reduced once at the end.
    ///
    /// # Safety
    /// - The CPU must have AVX-512F and AVX2 (for [`tree`]): `Isa::Avx512.is_available()`.
    /// - `q.x` must hold at least `nq·dim` values and `r.x` at least `nr·dim`: the raw loads
    ///   read the first `dim / 16 · 16` values of rows `0..nq` and `0..nr`.
    ///
    /// The sums and `out` are indexed with bounds checks (a short one panics), and no
    /// alignment is needed.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn tile_avx512(q: Rows, r: Rows, dim: usize, nq: usize, nr: usize, out: &mut [f32], ldo: usize) {
        let chunks = dim / LANES;
        let blocks = nr.div_ceil(RP);
        let mut part = vec![_mm512_setzero_ps(); blocks * QP * RP];
        for i0 in (0..nq).step_by(QP) {
            let qb = (nq - i0).min(QP);
            let qp = q.x.as_ptr().add(i0 * dim);
            for c0 in (0..chunks.max(1)).step_by(SLICE) {
                let cs = (c0, (c0 + SLICE).min(chunks));
                for (bj, j0) in (0..nr).step_by(RP).enumerate() {
                    let rb = (nr - j0).min(RP);
                    let (rp, pp) = (r.x.as_ptr().add(j0 * dim), part.as_mut_ptr().add(bj * QP * RP));
                    macro_rules! go {
                        ($($qn:literal),*; $rss:tt) => {
                            match qb { $($qn => go!(@r $qn; $rss),)* _ => unreachable!() }
                        };
                        (@r $qn:literal; [$($rn:literal),*]) => {
                            match rb { $($rn => block512::<$qn, $rn>(qp, rp, dim, cs, pp),)* _ => unreachable!() }
                        };
                    }
                    go!(1, 2, 3, 4, 5, 6, 7, 8; [1, 2, 3]);
                }
            }
            for (bj, j0) in (0..nr).step_by(RP).enumerate() {
                let rb = (nr - j0).min(RP);
                for i in 0..qb {
                    let a = &q.x[(i0 + i) * dim..][..dim];
                    for j in 0..rb {
                        let v = _mm512_castps_pd(part[bj * QP * RP + i * rb + j]);
                        let (lo, hi) = (
                            _mm256_castpd_ps(_mm512_castpd512_pd256(v)),
                            _mm256_castpd_ps(_mm512_extractf64x4_pd(v, 1)),
                        );
                        let sums = (q.sums[i0 + i], r.sums[j0 + j]);
                        out[(i0 + i) * ldo + j0 + j] = finish(tree(lo, hi), sums, a, &r.x[(j0 + j) * dim..][..dim]);
                    }
                }
            }
        }
    }

    /// [`super::lane_sum`] of the 16 lanes `lo` (0–7) and `hi` (8–15), in registers: the same
    /// halving order, so the same bits.
    ///
    /// # Safety
    /// The CPU must have AVX2. It touches no memory, so that is the whole contract.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn tree(lo: __m256, hi: __m256) -> f32 {
        let y = _mm256_add_ps(lo, hi);
        let z = _mm_add_ps(_mm256_castps256_ps128(y), _mm256_extractf128_ps(y, 1));
        let w = _mm_add_ps(z, _mm_movehl_ps(z, z));
        _mm_cvtss_f32(_mm_add_ss(w, _mm_shuffle_ps(w, w, 1)))
    }

    /// Pairs of `QB` queries × `RB` references, 16 lanes each in two registers, over the
    /// rows' first `chunks` chunks of 16 values.
    ///
    /// # Safety
    /// - The CPU must have AVX2.
    /// - `q` must be valid for reading `QB` rows `dim` apart, the first `16·chunks` values of
    ///   each (at least `(QB − 1)·dim + 16·chunks` values), and `r` likewise for `RB` rows.
    ///
    /// No alignment is needed: every load is unaligned.
    #[allow(clippy::needless_range_loop)]
    #[target_feature(enable = "avx2")]
    unsafe fn block256<const QB: usize, const RB: usize>(
        q: *const f32,
        r: *const f32,
        dim: usize,
        chunks: usize,
    ) -> [[f32; RB]; QB] {
        let mut acc = [[[_mm256_setzero_ps(); 2]; RB]; QB];
        for c in 0..chunks {
            let o = c * LANES;
            let mut qv = [[_mm256_setzero_ps(); 2]; QB];
            for (i, v) in qv.iter_mut().enumerate() {
                *v = [_mm256_loadu_ps(q.add(i * dim + o)), _mm256_loadu_ps(q.add(i * dim + o + 8))];
            }
            for j in 0..RB {
                let rv = [_mm256_loadu_ps(r.add(j * dim + o)), _mm256_loadu_ps(r.add(j * dim + o + 8))];
                for i in 0..QB {
                    for h in 0..2 {
                        acc[i][j][h] = _mm256_add_ps(acc[i][j][h], _mm256_max_ps(qv[i][h], rv[h]));
                    }
                }
            }
        }
        let mut sums = [[0.0f32; RB]; QB];
        for i in 0..QB {
            for j in 0..RB {
                sums[i][j] = tree(acc[i][j][0], acc[i][j][1]);
            }
        }
        sums
    }

    /// Writes the pairs of one register block through [`finish`].
    #[allow(clippy::too_many_arguments)]
    fn store<const QB: usize, const RB: usize>(
        maxima: &[[f32; RB]; QB],
        q: Rows,
        r: Rows,
        dim: usize,
        (i0, j0): (usize, usize),
        out: &mut [f32],
        ldo: usize,
    ) {
        for (i, row) in maxima.iter().enumerate() {
            let a = &q.x[(i0 + i) * dim..][..dim];
            for (j, &m) in row.iter().enumerate() {
                let sums = (q.sums[i0 + i], r.sums[j0 + j]);
                out[(i0 + i) * ldo + j0 + j] = finish(m, sums, a, &r.x[(j0 + j) * dim..][..dim]);
            }
        }
    }

    /// The AVX2 tile: register blocks of 2 × 2 pairs over whole rows (1 × 1, 1 × 2 and 2 × 1
    /// at the tile's edges).
    ///
    /// # Safety
    /// - The CPU must have AVX2.
    /// - `q.x` must hold at least `nq·dim` values and `r.x` at least `nr·dim`: the raw loads
    ///   read the first `dim / 16 · 16` values of rows `0..nq` and `0..nr`.
    ///
    /// The sums and `out` are indexed with bounds checks (a short one panics), and no
    /// alignment is needed.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn tile_avx2(q: Rows, r: Rows, dim: usize, nq: usize, nr: usize, out: &mut [f32], ldo: usize) {
        let chunks = dim / LANES;
        for i0 in (0..nq).step_by(2) {
            for j0 in (0..nr).step_by(2) {
                let (qp, rp) = (q.x.as_ptr().add(i0 * dim), r.x.as_ptr().add(j0 * dim));
                let at = (i0, j0);
                match ((nq - i0).min(2), (nr - j0).min(2)) {
                    (1, 1) => store(&block256::<1, 1>(qp, rp, dim, chunks), q, r, dim, at, out, ldo),
                    (1, _) => store(&block256::<1, 2>(qp, rp, dim, chunks), q, r, dim, at, out, ldo),
                    (_, 1) => store(&block256::<2, 1>(qp, rp, dim, chunks), q, r, dim, at, out, ldo),
                    _ => store(&block256::<2, 2>(qp, rp, dim, chunks), q, r, dim, at, out, ldo),
                }
            }
        }
    }
}
