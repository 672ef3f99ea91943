//! SeqSLAM's mean-absolute-difference matrix on the CPU, with SIMD and cache blocking
//! (the CPU function of `shaders/difference.wgsl`).
//!
//! Every pair's sum is the same arithmetic whatever path runs it: 16 partial f32 sums,
//! lane `l` adding `|q[16c + l] − r[16c + l]|` for c = 0, 1, … in order, then the 16
//! lanes added left to right, then the tail (`dim % 16` values) and one division. The
//! AVX-512 path keeps a pair's 16 lanes in one register, the AVX2 path in two, the
//! scalar path in an array, so all three give the same bits (the tests check it) and
//! results do not depend on the thread count.
//!
//! Blocking: the references are split into tiles of [`TILE_R`] rows (about 1 MiB at
//! 64×32 frames, so a tile stays in a core's L2 cache) run in parallel; each tile meets
//! every query of the block in register blocks of 4 queries × 4 references (AVX-512) or
//! 2 × 2 (AVX2), so each loaded vector serves four pairs.

use super::gemm::Isa;
use rayon::prelude::*;

/// References per parallel task.
pub const TILE_R: usize = 128;
/// Values per lane group (one AVX-512 register).
const LANES: usize = 16;

/// The per-pair finish shared by every path: the 16 lanes left to right, the tail, the mean.
fn finish(lanes: &[f32; LANES], a: &[f32], b: &[f32]) -> f32 {
    let body = a.len() / LANES * LANES;
    let tail: f32 = a[body..].iter().zip(&b[body..]).map(|(x, y)| (x - y).abs()).sum();
    (lanes.iter().sum::<f32>() + tail) / a.len().max(1) as f32
}

/// `mean_f |a[f] − b[f]|` for one pair, the scalar path.
pub fn mean_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for l in 0..LANES {
            acc[l] += (x[l] - y[l]).abs();
        }
    }
    finish(&acc, a, b)
}

/// Writes `out[i·ldo + j] = mean |q_i − r_j|` for the rows `q: [nq, dim]` and `r: [nr, dim]`.
fn tile(isa: Isa, q: &[f32], r: &[f32], dim: usize, out: &mut [f32], ldo: usize) {
    let (nq, nr) = (q.len() / dim.max(1), r.len() / dim.max(1));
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
                    out[i * ldo + j] = mean_abs_diff(&q[i * dim..][..dim], &r[j * dim..][..dim]);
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
    // each tile `[nq, ≤ TILE_R]` on its own, then gathered row by row
    let tiles: Vec<Vec<f32>> = (0..nr.div_ceil(TILE_R))
        .into_par_iter()
        .map(|t| {
            let (r0, r1) = (t * TILE_R, ((t + 1) * TILE_R).min(nr));
            let mut d = vec![0.0f32; nq * (r1 - r0)];
            tile(isa, q, &r[r0 * dim..r1 * dim], dim, &mut d, r1 - r0);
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
    use super::{finish, LANES};
    use std::arch::x86_64::*;

    /// Pairs of `QB` queries × `RB` references, 16 lanes each in one register.
    #[allow(clippy::needless_range_loop)] // index loops keep the accumulators in registers
    #[target_feature(enable = "avx512f")]
    unsafe fn block512<const QB: usize, const RB: usize>(
        q: *const f32,
        r: *const f32,
        dim: usize,
        chunks: usize,
    ) -> [[[f32; LANES]; RB]; QB] {
        let mut acc = [[_mm512_setzero_ps(); RB]; QB];
        for c in 0..chunks {
            let o = c * LANES;
            let mut qv = [_mm512_setzero_ps(); QB];
            for (i, v) in qv.iter_mut().enumerate() {
                *v = _mm512_loadu_ps(q.add(i * dim + o));
            }
            for j in 0..RB {
                let rv = _mm512_loadu_ps(r.add(j * dim + o));
                for i in 0..QB {
                    acc[i][j] = _mm512_add_ps(acc[i][j], _mm512_abs_ps(_mm512_sub_ps(qv[i], rv)));
                }
            }
        }
        let mut lanes = [[[0.0f32; LANES]; RB]; QB];
        for i in 0..QB {
            for j in 0..RB {
                _mm512_storeu_ps(lanes[i][j].as_mut_ptr(), acc[i][j]);
            }
        }
        lanes
    }

    /// Pairs of `QB` queries × `RB` references, 16 lanes each in two registers.
    #[allow(clippy::needless_range_loop)]
    #[target_feature(enable = "avx2")]
    unsafe fn block256<const QB: usize, const RB: usize>(
        q: *const f32,
        r: *const f32,
        dim: usize,
        chunks: usize,
    ) -> [[[f32; LANES]; RB]; QB] {
        let sign = _mm256_set1_ps(-0.0);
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
                        let d = _mm256_andnot_ps(sign, _mm256_sub_ps(qv[i][h], rv[h]));
                        acc[i][j][h] = _mm256_add_ps(acc[i][j][h], d);
                    }
                }
            }
        }
        let mut lanes = [[[0.0f32; LANES]; RB]; QB];
        for i in 0..QB {
            for j in 0..RB {
                _mm256_storeu_ps(lanes[i][j].as_mut_ptr(), acc[i][j][0]);
                _mm256_storeu_ps(lanes[i][j].as_mut_ptr().add(8), acc[i][j][1]);
            }
        }
        lanes
    }

    /// Writes the pairs of one register block through [`finish`].
    #[allow(clippy::too_many_arguments)]
    fn store<const QB: usize, const RB: usize>(
        lanes: &[[[f32; LANES]; RB]; QB],
        q: &[f32],
        r: &[f32],
        dim: usize,
        (i0, j0): (usize, usize),
        out: &mut [f32],
        ldo: usize,
    ) {
        for (i, row) in lanes.iter().enumerate() {
            let a = &q[(i0 + i) * dim..][..dim];
            for (j, l) in row.iter().enumerate() {
                out[(i0 + i) * ldo + j0 + j] = finish(l, a, &r[(j0 + j) * dim..][..dim]);
            }
        }
    }

    /// Generates a tile driver over register blocks of at most `$qb × $rb` pairs.
    macro_rules! tile_fn {
        ($name:ident, $block:ident, $feature:literal, $qb:literal, $rb:literal, [$($qs:literal),*], [$($rs:literal),*]) => {
            /// # Safety
            /// The CPU must have the path's instructions; `q`, `r` hold `nq`, `nr` rows of `dim`.
            #[target_feature(enable = $feature)]
            pub unsafe fn $name(q: &[f32], r: &[f32], dim: usize, nq: usize, nr: usize, out: &mut [f32], ldo: usize) {
                let chunks = dim / LANES;
                for i0 in (0..nq).step_by($qb) {
                    let qb = (nq - i0).min($qb);
                    for j0 in (0..nr).step_by($rb) {
                        let rb = (nr - j0).min($rb);
                        let (qp, rp) = (q.as_ptr().add(i0 * dim), r.as_ptr().add(j0 * dim));
                        // every (queries, references) shape a tile's edge can leave
                        tile_fn!(@dispatch $block, qb, rb, qp, rp, dim, chunks, q, r, (i0, j0), out, ldo, [$($qs),*], [$($rs),*]);
                    }
                }
            }
        };
        (@dispatch $block:ident, $qb:ident, $rb:ident, $qp:ident, $rp:ident, $dim:ident, $chunks:ident, $q:ident, $r:ident, $at:expr, $out:ident, $ldo:ident, [$($qs:literal),*], $rss:tt) => {
            match $qb {
                $($qs => tile_fn!(@inner $block, $qs, $rb, $qp, $rp, $dim, $chunks, $q, $r, $at, $out, $ldo, $rss),)*
                _ => unreachable!(),
            }
        };
        (@inner $block:ident, $qn:literal, $rb:ident, $qp:ident, $rp:ident, $dim:ident, $chunks:ident, $q:ident, $r:ident, $at:expr, $out:ident, $ldo:ident, [$($rs:literal),*]) => {
            match $rb {
                $($rs => store(&$block::<$qn, $rs>($qp, $rp, $dim, $chunks), $q, $r, $dim, $at, $out, $ldo),)*
                _ => unreachable!(),
            }
        };
    }

    tile_fn!(tile_avx512, block512, "avx512f", 4, 4, [1, 2, 3, 4], [1, 2, 3, 4]);
    tile_fn!(tile_avx2, block256, "avx2", 2, 2, [1, 2], [1, 2]);
}
