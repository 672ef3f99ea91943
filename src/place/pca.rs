//! The leading principal directions of a set of descriptors, for maps whose references are
//! scanned in fewer dimensions than they have ([`super::map`], `loopgan index --dims K`).
//!
//! The directions are those of the uncentred second moment `XᵀX` (the rank-K subspace that
//! keeps the most of the rows' squared length, so that `q·r ≈ (Pq)·(Pr)` for rows near it),
//! found by randomised subspace iteration (Halko, Martinsson & Tropp 2011, Alg. 4.4 with
//! Rayleigh–Ritz): a seeded Gaussian start of K + 16 columns, [`POWER_ITERATIONS`] rounds of
//! `Z ← orth(Xᵀ·X·Z)`, then the eigenvectors of `(XZ)ᵀ(XZ)` by cyclic Jacobi. The products
//! with X are sgemm calls (`O(N·D·K)` each); the rest is `O(D·K²)` in f64.

use super::Descriptors;
use crate::cpu::gemm::{sgemm, Mat};
use crate::error::{Error, Result};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

/// Rounds of subspace iteration: each makes the spectrum's ratios bite once more.
pub const POWER_ITERATIONS: usize = 4;
/// Columns beyond K in the iterated subspace.
const OVERSAMPLE: usize = 16;

/// The `k` leading principal directions (uncentred) of the rows of `x: [N, D]`, as
/// orthonormal rows `[k, D]`, leading first; deterministic for a `seed`. Needs 1 ≤ k ≤ D.
/// When the rows span fewer than k dimensions, the surplus directions are 0.
pub fn principal_directions(x: &Descriptors, k: usize, seed: u64) -> Result<Descriptors> {
    let (n, d) = (x.len(), x.dim);
    if k == 0 || k > d || n == 0 {
        return Err(Error::Invalid(format!("principal directions: {k} of {n} rows of {d} values")));
    }
    let l = (k + OVERSAMPLE).min(d);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // z: [D, l] row-major, its columns the subspace
    let mut z: Vec<f32> = (0..d * l).map(|_| StandardNormal.sample(&mut rng)).collect();
    orthonormalise_columns(&mut z, d, l);
    let mut y = vec![0.0f32; n * l];
    for _ in 0..POWER_ITERATIONS {
        sgemm((n, l, d), Mat::n(&x.data), Mat::n(&z), &mut y, false, rayon::current_num_threads());
        sgemm((d, l, n), Mat::t(&x.data), Mat::n(&y), &mut z, false, rayon::current_num_threads());
        orthonormalise_columns(&mut z, d, l);
    }
    // Rayleigh–Ritz: the eigenvectors of Zᵀ·XᵀX·Z = (XZ)ᵀ(XZ), an l × l matrix
    sgemm((n, l, d), Mat::n(&x.data), Mat::n(&z), &mut y, false, rayon::current_num_threads());
    let mut g = vec![0.0f32; l * l];
    sgemm((l, l, n), Mat::t(&y), Mat::n(&y), &mut g, false, rayon::current_num_threads());
    let g: Vec<f64> = (0..l * l).map(|i| (g[i] as f64 + g[(i % l) * l + i / l] as f64) / 2.0).collect();
    let (values, vectors) = jacobi_eigen(g, l);
    let mut order: Vec<usize> = (0..l).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    // direction j = Z · (eigenvector order[j]): [k, D] = Vₖᵀ · Zᵀ, Vₖ the leading eigenvectors [l, k]
    let vk: Vec<f32> = (0..l)
        .flat_map(|i| order.iter().take(k).map(move |&e| (i, e)))
        .map(|(i, e)| vectors[i * l + e] as f32)
        .collect();
    let mut out = vec![0.0f32; k * d];
    sgemm((k, d, l), Mat::t(&vk), Mat::t(&z), &mut out, false, rayon::current_num_threads());
    Descriptors::new(d, out)
}

/// `x: [N, D]` in the directions `basis: [K, D]`: `[N, K]`, row i = `basis · xᵢ`.
pub fn project(x: &Descriptors, basis: &Descriptors) -> Result<Descriptors> {
    if x.dim != basis.dim {
        return Err(Error::Invalid(format!(
            "projecting descriptors of {} values onto directions of {}",
            x.dim, basis.dim
        )));
    }
    let (n, k) = (x.len(), basis.len());
    let mut out = vec![0.0f32; n * k];
    if n > 0 && k > 0 {
        sgemm((n, k, x.dim), Mat::n(&x.data), Mat::t(&basis.data), &mut out, false, rayon::current_num_threads());
    }
    Descriptors::new(k.max(1), out)
}

/// Classical Gram–Schmidt twice ("CGS2", as stable as modified Gram–Schmidt), in f64 with the
/// dot products and updates on every core, on the `cols` columns of the row-major
/// `m: [rows, cols]`; a column that is (numerically) in the span of the earlier ones becomes 0.
fn orthonormalise_columns(m: &mut [f32], rows: usize, cols: usize) {
    let mut c: Vec<Vec<f64>> = (0..cols).map(|j| (0..rows).map(|i| m[i * cols + j] as f64).collect()).collect();
    for j in 0..cols {
        let (done, rest) = c.split_at_mut(j);
        let col = &mut rest[0];
        let before = col.iter().map(|v| v * v).sum::<f64>().sqrt();
        for _ in 0..2 {
            let r: Vec<f64> = done.par_iter().map(|q| q.iter().zip(col.iter()).map(|(a, b)| a * b).sum()).collect();
            col.par_chunks_mut(1024).enumerate().for_each(|(b, part)| {
                for (p, q) in done.iter().enumerate() {
                    for (v, a) in part.iter_mut().zip(&q[b * 1024..]) {
                        *v -= r[p] * a;
                    }
                }
            });
        }
        let norm = col.iter().map(|v| v * v).sum::<f64>().sqrt();
        let keep = norm > 1e-6 * before && norm > 0.0;
        for v in col.iter_mut() {
            *v = if keep { *v / norm } else { 0.0 };
        }
    }
    for (j, col) in c.iter().enumerate() {
        for (i, v) in col.iter().enumerate() {
            m[i * cols + j] = *v as f32;
        }
    }
}

/// Eigenvalues and eigenvectors (columns of the row-major `[n, n]` result) of the symmetric
/// `a: [n, n]`, by cyclic Jacobi rotations until the off-diagonal part is negligible.
fn jacobi_eigen(mut a: Vec<f64>, n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut v = vec![0.0f64; n * n];
    for i in 0..n {
        v[i * n + i] = 1.0;
    }
    let scale: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    for _sweep in 0..100 {
        let off: f64 = (0..n)
            .flat_map(|i| (0..n).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i * n + j].powi(2))
            .sum::<f64>()
            .sqrt();
        if off <= 1e-14 * scale || scale == 0.0 {
            break;
        }
        for p in 0..n {
            for q in p + 1..n {
                let apq = a[p * n + q];
                if apq.abs() <= 1e-300 {
                    continue;
                }
                let (app, aqq) = (a[p * n + p], a[q * n + q]);
                let theta = (aqq - app) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // rows and columns p, q of a; columns p, q of v
                for k in 0..n {
                    let (akp, akq) = (a[k * n + p], a[k * n + q]);
                    a[k * n + p] = c * akp - s * akq;
                    a[k * n + q] = s * akp + c * akq;
                }
                for k in 0..n {
                    let (apk, aqk) = (a[p * n + k], a[q * n + k]);
                    a[p * n + k] = c * apk - s * aqk;
                    a[q * n + k] = s * apk + c * aqk;
                }
                for k in 0..n {
                    let (vkp, vkq) = (v[k * n + p], v[k * n + q]);
                    v[k * n + p] = c * vkp - s * vkq;
                    v[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ((0..n).map(|i| a[i * n + i]).collect(), v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Jacobi recovers a known spectrum; the directions of rows drawn from a 3-dimensional
    /// subspace of 20 span it, orthonormal, the leading one first, and the surplus ones are 0.
    #[test]
    fn finds_the_subspace_of_low_rank_rows() {
        // a = Q diag(5, 2, 1) Qᵀ with a rotation Q in the (0, 1) plane
        let (c, s) = (0.6f64, 0.8f64);
        let a = vec![
            5.0 * c * c + 2.0 * s * s,
            (5.0 - 2.0) * c * s,
            0.0,
            (5.0 - 2.0) * c * s,
            5.0 * s * s + 2.0 * c * c,
            0.0,
            0.0,
            0.0,
            1.0,
        ];
        let (vals, vecs) = jacobi_eigen(a, 3);
        let mut sorted = vals.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        for (g, w) in sorted.iter().zip([5.0, 2.0, 1.0]) {
            assert!((g - w).abs() < 1e-12, "{vals:?}");
        }
        let top = (0..3).max_by(|&i, &j| vals[i].total_cmp(&vals[j])).unwrap();
        assert!((vecs[top].abs() - 0.6).abs() < 1e-12 && (vecs[3 + top].abs() - 0.8).abs() < 1e-12);

        // rows = a·u + b·v + c·w with large, medium and small weights
        let d = 20;
        let basis: Vec<Vec<f32>> =
            (0..3).map(|k| (0..d).map(|i| if i % 3 == k { 1.0 } else { 0.0 }).collect()).collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut data = Vec::new();
        for _ in 0..200 {
            let w: [f32; 3] = [10.0, 3.0, 1.0]
                .map(|s: f32| s * <StandardNormal as Distribution<f32>>::sample(&StandardNormal, &mut rng));
            data.extend((0..d).map(|i| (0..3).map(|k| w[k] * basis[k][i]).sum::<f32>()));
        }
        let x = Descriptors::new(d, data).unwrap();
        let p = principal_directions(&x, 5, 1).unwrap();
        assert_eq!((p.len(), p.dim), (5, d));
        for i in 0..3 {
            let n: f32 = p.row(i).iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4, "row {i} norm² {n}");
            for j in 0..i {
                let dot: f32 = p.row(i).iter().zip(p.row(j)).map(|(a, b)| a * b).sum();
                assert!(dot.abs() < 1e-4);
            }
            // in the span, and the leading one is basis 0 (up to sign and the √(1/7) spread)
            let inside: f32 = (0..3)
                .map(|k| {
                    p.row(i).iter().zip(&basis[k]).map(|(a, b)| a * b).sum::<f32>().powi(2)
                        / basis[k].iter().sum::<f32>()
                })
                .sum();
            assert!((inside - 1.0).abs() < 1e-3, "direction {i} leaves the span: {inside}");
        }
        let lead: f32 = p.row(0).iter().zip(&basis[0]).map(|(a, b)| a * b).sum::<f32>().powi(2) / 7.0;
        assert!(lead > 0.99, "{lead}");
        for i in 3..5 {
            // rank 3: the rest carry nothing of the rows
            let proj = project(&x, &p).unwrap();
            let e: f32 = (0..x.len()).map(|r| proj.row(r)[i].powi(2)).sum();
            assert!(e < 1e-3, "direction {i} holds {e}");
        }
    }
}
