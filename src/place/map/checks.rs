//! The content checks of a map: what [`super::Map::build`] must never write and
//! [`super::Map::load`] must never accept, whatever its checksum says (a file can be edited
//! and its checksum recomputed). Each check gives the problem in words; the caller adds the
//! file or the flags to change.

use super::{Part, Projection};
use crate::place::Descriptors;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use std::collections::HashMap;

/// The fewest references a map holds: a match's confidence compares the best reference with
/// another.
pub const MIN_REFERENCES: usize = 2;

/// How far a reference row's length may be from 1: rows are scaled to unit length in f64 and
/// rounded to f32, which leaves them within about 10⁻⁷·√D of it (10⁻⁵ at D = 4096), so this
/// is a hundred times that and far below any edit that means something.
pub const UNIT_TOLERANCE: f64 = 1e-3;

/// Two rows closer than this in every value are the same descriptor (the rounding of one
/// frame's descriptor computed at two positions of a batch is below 10⁻⁶).
pub const SAME_TOLERANCE: f32 = 1e-5;

/// How far `projection · projectionᵀ` may be from the identity, per entry: the directions are
/// orthonormalised in f64 and rounded to f32 (about 10⁻⁷·√D), a hundred times that.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// How far `projected` may be from `references · projectionᵀ`, per value: f32 products of D
/// terms of unit rows, off by about 10⁻⁷·√D, a hundred times that. It is checked on random ±1
/// combinations of each row's values (Freivalds' check: a pass over the rows, not the
/// `N·K·D` of the product), each allowed this times √K.
pub const PROJECTED_TOLERANCE: f64 = 1e-3;

/// The random combinations of Freivalds' check.
const COMBINATIONS: u64 = 2;

/// The references' checks: at least [`MIN_REFERENCES`], one name per row and each name once,
/// unit rows (so no zero row), and not all the same descriptor.
pub fn references(names: &[String], refs: &Descriptors) -> Result<(), String> {
    let n = refs.len();
    if n < MIN_REFERENCES {
        return Err(format!(
            "{n} reference(s): a map needs at least {MIN_REFERENCES} (a match's confidence compares its best reference \
             with another)"
        ));
    }
    if names.len() != n {
        return Err(format!("`references` has {n} rows for {} names", names.len()));
    }
    let mut seen: HashMap<&str, usize> = HashMap::with_capacity(n);
    for (i, name) in names.iter().enumerate() {
        if let Some(j) = seen.insert(name.as_str(), i) {
            return Err(format!(
                "references {j} and {i} are both named {name:?}: each reference is one file, named once"
            ));
        }
    }
    let off = (0..n).into_par_iter().find_first(|&i| (row_length(refs.row(i)) - 1.0).abs() > UNIT_TOLERANCE);
    if let Some(i) = off {
        let len = row_length(refs.row(i));
        return Err(if len == 0.0 {
            format!("reference {i} ({:?}) is a descriptor of zeros, which matches nothing", names[i])
        } else {
            format!("reference {i} ({:?}) has length {len}, where rows are unit (± {UNIT_TOLERANCE})", names[i])
        });
    }
    if all_same(refs) {
        return Err(format!("all {n} references are the same descriptor: a map of them cannot tell them apart"));
    }
    Ok(())
}

/// A row's Euclidean length, in f64.
pub fn row_length(row: &[f32]) -> f64 {
    row.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt()
}

/// Whether every row of `refs` is its first within [`SAME_TOLERANCE`].
pub fn all_same(refs: &Descriptors) -> bool {
    let first = refs.row(0);
    (1..refs.len()).into_par_iter().all(|i| refs.row(i).iter().zip(first).all(|(a, b)| (a - b).abs() <= SAME_TOLERANCE))
}

/// The statistics' checks: each scale (1/σ, or 0 for a constant dimension) ≥ 0.
pub fn stats(parts: &[Part]) -> Result<(), String> {
    for (k, p) in parts.iter().enumerate() {
        let Some(s) = &p.stats else { continue };
        if let Some(j) = s.scale.iter().position(|&v| !(v >= 0.0 && v.is_finite())) {
            return Err(format!(
                "`stats.{k}.scale` holds {} at {j}: a scale is 1/σ of the references (0 for a constant value), never \
                 negative",
                s.scale[j]
            ));
        }
        if let Some(j) = s.mean.iter().position(|v| !v.is_finite()) {
            return Err(format!("`stats.{k}.mean` holds {} at {j}", s.mean[j]));
        }
    }
    Ok(())
}

/// The most principal directions a map of `n` references of `dim` values is scanned in:
/// fewer than either (K ≥ N or K ≥ D would scan no fewer values than the rows themselves).
pub fn most_dims(n: usize, dim: usize) -> usize {
    n.min(dim).saturating_sub(1)
}

/// The projection's checks: fewer directions than references and values ([`most_dims`]),
/// orthonormal directions ([`ORTHONORMAL_TOLERANCE`]), and `projected` the references in them
/// ([`PROJECTED_TOLERANCE`]).
pub fn projection(refs: &Descriptors, pr: &Projection) -> Result<(), String> {
    let (n, d, k) = (refs.len(), refs.dim, pr.basis.len());
    if pr.basis.dim != d || pr.references.len() != n || pr.references.dim != k {
        return Err(format!(
            "`projection` [{k}, {}] and `projected` [{}, {}] do not fit `references` [{n}, {d}]",
            pr.basis.dim,
            pr.references.len(),
            pr.references.dim
        ));
    }
    if k == 0 || k > most_dims(n, d) {
        return Err(format!(
            "{k} principal directions for {n} references of {d} values: at most {} can be kept",
            most_dims(n, d)
        ));
    }
    let worst = (0..k)
        .into_par_iter()
        .map(|a| {
            let ra = pr.basis.row(a);
            (0..k)
                .map(|b| {
                    let dot: f64 = ra.iter().zip(pr.basis.row(b)).map(|(&x, &y)| x as f64 * y as f64).sum();
                    ((dot - if a == b { 1.0 } else { 0.0 }).abs(), a, b)
                })
                .fold((0.0, 0, 0), |m, t| if t.0 > m.0 { t } else { m })
        })
        .reduce(|| (0.0, 0, 0), |m, t| if t.0 > m.0 { t } else { m });
    if worst.0 > ORTHONORMAL_TOLERANCE {
        let (_, a, b) = worst;
        return Err(format!(
            "the `projection` directions are not orthonormal: directions {a} and {b} have the product {:.6} (± \
             {ORTHONORMAL_TOLERANCE} of {})",
            pr.basis.row(a).iter().zip(pr.basis.row(b)).map(|(&x, &y)| x as f64 * y as f64).sum::<f64>(),
            if a == b { 1 } else { 0 }
        ));
    }
    let allowed = PROJECTED_TOLERANCE * (k as f64).sqrt();
    for c in 0..COMBINATIONS {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(c);
        let signs: Vec<f64> = (0..k).map(|_| if rng.gen::<bool>() { 1.0 } else { -1.0 }).collect();
        // u = projectionᵀ · signs, so that referencesᵢ · u is projectedᵢ · signs for consistent files
        let mut u = vec![0.0f64; d];
        for (j, s) in signs.iter().enumerate() {
            for (ui, &b) in u.iter_mut().zip(pr.basis.row(j)) {
                *ui += s * b as f64;
            }
        }
        let bad = (0..n).into_par_iter().find_first(|&i| {
            let want: f64 = refs.row(i).iter().zip(&u).map(|(&r, &x)| r as f64 * x).sum();
            let got: f64 = pr.references.row(i).iter().zip(&signs).map(|(&p, &s)| p as f64 * s).sum();
            let diff = (got - want).abs();
            diff.is_nan() || diff > allowed
        });
        if let Some(i) = bad {
            return Err(format!(
                "`projected` row {i} is not reference {i} in the `projection` directions (checked on a random combination \
                 of its values, ± {allowed:.2e})"
            ));
        }
    }
    Ok(())
}
