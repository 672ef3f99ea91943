//! The multi-similarity loss on the CPU over a similarity matrix `[N, M]`, one rayon task
//! per row ([`MsGeom`] defines it).
//!
//! Each of a row's two terms is `log(1 + Σ_k e^{z_k})` over its kept entries, computed as
//! `m + log(e^{−m} + Σ_k e^{z_k − m})` with `m = max(0, max_k z_k)`: no exponent is positive,
//! so any finite similarities and scales are safe. The mining decisions are made in f32
//! (`S_ip − ε < max_n S_in`, `S_in + ε > min_p S_ip`, the empty sets' max and min the extreme
//! finite values), the same comparisons the kernel makes; the sums are f64, the rows' losses
//! added in row order, so the result does not depend on the thread count.

use super::cross_entropy::{CeGeom, SoftmaxCrossEntropy};
use crate::error::{shape_err, Result};
use rayon::prelude::*;

/// The multi-similarity loss (Wang et al., CVPR 2019) over a similarity matrix `[N, M]`:
/// which entries are positives, left out or negatives (as a [`SoftmaxCrossEntropy`]'s
/// targets and exclusions say: a row's included columns that are not its positives are its
/// negatives), and the loss's settings. Row i's loss is
/// `(1/α) log(1 + Σ_{p} e^{−α(S_ip − λ)}) + (1/β) log(1 + Σ_{n} e^{β(S_in − λ)})`
/// over its kept positives p and negatives n; the loss is the mean over rows with positives.
/// With mining ε, a positive is kept only if `S_ip − ε < max_n S_in` and a negative only if
/// `S_in + ε > min_p S_ip` (the paper's hard-pair mining; a row without negatives keeps no
/// positive).
#[derive(Clone, Debug, PartialEq)]
pub struct MultiSimilarity {
    pub pairs: SoftmaxCrossEntropy,
    /// α, the positives' scale (2 in the paper).
    pub alpha: f32,
    /// β, the negatives' scale (50 in the paper).
    pub beta: f32,
    /// λ, the similarity margin both terms are measured from (0.5 for cosines).
    pub base: f32,
    /// ε of the hard-pair mining, in 0..=1 (0.1 in the paper); None: every pair is kept.
    pub mining: Option<f32>,
}

/// A checked [`MultiSimilarity`]: the pairs' layout and each entry's role.
#[derive(Clone, Debug, PartialEq)]
pub struct MsGeom {
    pub ce: CeGeom,
    pub alpha: f32,
    pub beta: f32,
    pub base: f32,
    pub mining: Option<f32>,
}

/// What an entry of a [`MultiSimilarity`]'s matrix is to its row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    LeftOut,
    Positive,
    Negative,
}

impl Role {
    /// The code the kernels read: 0 left out, 1 positive, 2 negative.
    pub fn code(self) -> f32 {
        match self {
            Role::LeftOut => 0.0,
            Role::Positive => 1.0,
            Role::Negative => 2.0,
        }
    }
}

impl MultiSimilarity {
    /// The paper's settings (α 2, β 50, λ 0.5) over `pairs`, with its mining (ε 0.1) or none.
    pub fn paper(pairs: SoftmaxCrossEntropy, mining: bool) -> Self {
        MultiSimilarity { pairs, alpha: 2.0, beta: 50.0, base: 0.5, mining: mining.then_some(0.1) }
    }

    /// Checks the settings and the pairs against `sim: [N, M]`: α, β positive and finite, λ
    /// finite, ε in 0..=1 (a margin on similarities, and beyond 1 the mining's empty-set rule
    /// could not be kept in f32).
    pub fn geom(&self, op: &'static str, sim: &[usize]) -> Result<MsGeom> {
        for (name, v) in [("alpha", self.alpha), ("beta", self.beta)] {
            if !(v.is_finite() && v > 0.0) {
                return shape_err(op, format!("{name} must be finite and > 0 (the paper uses α 2, β 50), got {v}"));
            }
        }
        if !self.base.is_finite() {
            return shape_err(op, format!("the margin λ must be finite (0.5 for cosines), got {}", self.base));
        }
        if let Some(e) = self.mining.filter(|e| !(0.0..=1.0).contains(e)) {
            return shape_err(op, format!("the mining margin ε must be in 0..=1 (the paper uses 0.1), got {e}"));
        }
        let ce = self.pairs.geom(op, sim)?;
        Ok(MsGeom { ce, alpha: self.alpha, beta: self.beta, base: self.base, mining: self.mining })
    }
}

impl MsGeom {
    /// What entry (i, j) is to row i.
    pub fn role(&self, i: usize, j: usize) -> Role {
        if !self.ce.included(i, j) {
            Role::LeftOut
        } else if self.ce.positives(i).contains(&j) {
            Role::Positive
        } else {
            Role::Negative
        }
    }

    /// Every entry's role, row-major `[n, m]` ([`MsGeom::role`] without its search of the
    /// positives).
    pub fn roles(&self) -> Vec<Role> {
        let (n, m) = (self.ce.n, self.ce.m);
        let mut r = vec![Role::LeftOut; n * m];
        for i in 0..n {
            for j in 0..m {
                if self.ce.included(i, j) {
                    r[i * m + j] = Role::Negative;
                }
            }
            for &p in self.ce.positives(i) {
                r[i * m + p] = Role::Positive;
            }
        }
        r
    }
}

/// One term of a row: the max exponent (at least 0) and `Σ e^{z − max}` over its kept
/// entries.
#[derive(Clone, Copy)]
struct Side {
    max: f64,
    sum: f64,
}

impl Side {
    /// `log(1 + Σ e^z)`.
    fn softplus_lse(self) -> f64 {
        self.max + ((-self.max).exp() + self.sum).ln()
    }

    /// `∂ log(1 + Σ e^z) / ∂z_k`.
    fn share(self, z: f64) -> f64 {
        (z - self.max).exp() / ((-self.max).exp() + self.sum)
    }
}

/// A row's kept entries with their exponents, `(column, role, z)`: the mining thresholds
/// first (when mining), then one pass over the row.
fn kept(g: &MsGeom, roles: &[Role], row: &[f32]) -> Vec<(usize, Role, f64)> {
    let (mut max_neg, mut min_pos) = (f32::MIN, f32::MAX);
    if g.mining.is_some() {
        for (&s, &r) in row.iter().zip(roles) {
            match r {
                Role::Negative => max_neg = max_neg.max(s),
                Role::Positive => min_pos = min_pos.min(s),
                Role::LeftOut => {}
            }
        }
    }
    let (a, b, base) = (g.alpha as f64, g.beta as f64, g.base as f64);
    let keep = |r: Role, s: f32| match (r, g.mining) {
        (Role::LeftOut, _) => false,
        (_, None) => true,
        (Role::Positive, Some(e)) => s - e < max_neg,
        (Role::Negative, Some(e)) => s + e > min_pos,
    };
    row.iter()
        .zip(roles)
        .enumerate()
        .filter(|&(_, (&s, &r))| keep(r, s))
        .map(|(j, (&s, &r))| (j, r, if r == Role::Positive { -a * (s as f64 - base) } else { b * (s as f64 - base) }))
        .collect()
}

/// A row's two terms (positives, negatives) over its `kept` entries.
fn sides(kept: &[(usize, Role, f64)]) -> [Side; 2] {
    let side = |want: Role| {
        let of = || kept.iter().filter(move |e| e.1 == want).map(|e| e.2);
        let max = of().fold(0.0f64, f64::max);
        Side { max, sum: of().map(|z| (z - max).exp()).sum() }
    };
    [side(Role::Positive), side(Role::Negative)]
}

/// The mean over rows with positives of their loss → a scalar; sim: `[N, M]` as rows of
/// `g.ce.m`.
pub fn forward(sim: &[f32], g: &MsGeom) -> f32 {
    let roles = g.roles();
    let m = g.ce.m;
    let losses: Vec<f64> = sim
        .par_chunks(m)
        .zip(roles.par_chunks(m))
        .enumerate()
        .map(|(i, (row, roles))| {
            if g.ce.positives(i).is_empty() {
                return 0.0;
            }
            let [p, n] = sides(&kept(g, roles, row));
            p.softplus_lse() / g.alpha as f64 + n.softplus_lse() / g.beta as f64
        })
        .collect();
    (losses.iter().sum::<f64>() / g.ce.counted as f64) as f32
}

/// Gradient of [`forward`] with respect to the similarities, times the upstream scalar
/// `up`: `−up·e^{z−m_p}/(e^{−m_p} + Σ_p)/R` on kept positives, `+up·e^{z−m_n}/(e^{−m_n} +
/// Σ_n)/R` on kept negatives (R the rows with positives), 0 elsewhere. `[N, M]`.
pub fn backward(sim: &[f32], g: &MsGeom, up: f32) -> Vec<f32> {
    let roles = g.roles();
    let m = g.ce.m;
    let k = up as f64 / g.ce.counted as f64;
    let mut dx = super::pool::take(sim.len());
    dx.par_chunks_mut(m).zip(sim.par_chunks(m).zip(roles.par_chunks(m))).enumerate().for_each(
        |(i, (dx, (row, roles)))| {
            dx.fill(0.0);
            if g.ce.positives(i).is_empty() {
                return;
            }
            let kept = kept(g, roles, row);
            let [p, n] = sides(&kept);
            for (j, r, z) in kept {
                dx[j] = match r {
                    Role::Positive => (-k * p.share(z)) as f32,
                    _ => (k * n.share(z)) as f32,
                };
            }
        },
    );
    dx
}
