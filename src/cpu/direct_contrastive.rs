//! Direct f64 loops for the contrastive-descriptor ops (row-wise L2 normalisation, softmax
//! cross-entropy and the multi-similarity loss): the textbook definitions, as the reference of the CPU
//! reference and the anchor of finite differences.

use super::cross_entropy::CeGeom;
use super::multi_similarity::{MsGeom, Role};

/// `y = x / max(‖x_row‖, eps)` for x `[n, d]`.
pub fn l2_normalize(x: &[f64], d: usize, eps: f64) -> Vec<f64> {
    x.chunks(d)
        .flat_map(|r| {
            let n = r.iter().map(|v| v * v).sum::<f64>().sqrt().max(eps);
            r.iter().map(move |v| v / n)
        })
        .collect()
}

/// Gradient of [`l2_normalize`] for upstream `g`, from the chain rule through
/// `y_k = x_k / n`, `n = ‖x‖` (n ≥ eps): `∂y_k/∂x_j = δ_kj/n − x_k·x_j/n³`; below eps the
/// clamped norm is a constant: `∂y_k/∂x_j = δ_kj/eps`.
pub fn l2_normalize_backward(x: &[f64], g: &[f64], d: usize, eps: f64) -> Vec<f64> {
    let mut dx = vec![0.0; x.len()];
    for (r, (xr, gr)) in x.chunks(d).zip(g.chunks(d)).enumerate() {
        let n = xr.iter().map(|v| v * v).sum::<f64>().sqrt();
        for j in 0..d {
            dx[r * d + j] = if n >= eps {
                (0..d).map(|k| gr[k] * (if k == j { 1.0 / n } else { 0.0 } - xr[k] * xr[j] / n.powi(3))).sum()
            } else {
                gr[j] / eps
            };
        }
    }
    dx
}

/// `log softmax` of row `i` over its included columns, from the definition
/// `x_ij − log Σ_k exp(x_ik)` with the max taken out (exp of a large logit would overflow
/// even in f64); excluded columns give `None`.
fn log_softmax(g: &CeGeom, i: usize, row: &[f64]) -> Vec<Option<f64>> {
    let incl: Vec<f64> = (0..g.m).filter(|&j| g.included(i, j)).map(|j| row[j]).collect();
    let max = incl.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = max + incl.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
    (0..g.m).map(|j| g.included(i, j).then(|| row[j] - lse)).collect()
}

/// Softmax cross-entropy of logits `[n, m]`: the mean over rows with positives of
/// `−(1/|P_i|) Σ_{p ∈ P_i} log softmax(row i)[p]`, and its gradient times `up`:
/// `up·(softmax_ij − [j ∈ P_i]/|P_i|)/counted` (0 on excluded entries and empty rows).
pub fn softmax_cross_entropy(x: &[f64], g: &CeGeom, up: f64) -> (f64, Vec<f64>) {
    let mut loss = 0.0;
    let mut dx = vec![0.0; x.len()];
    for i in 0..g.n {
        let pos = g.positives(i);
        if pos.is_empty() {
            continue;
        }
        let row = &x[i * g.m..(i + 1) * g.m];
        let ls = log_softmax(g, i, row);
        loss -= pos.iter().map(|&p| ls[p].expect("positives are included")).sum::<f64>() / pos.len() as f64;
        for j in 0..g.m {
            if let Some(l) = ls[j] {
                let onehot = if pos.contains(&j) { 1.0 / pos.len() as f64 } else { 0.0 };
                dx[i * g.m + j] = up * (l.exp() - onehot) / g.counted as f64;
            }
        }
    }
    (loss / g.counted as f64, dx)
}

/// `log(1 + Σ_k e^{z_k})` and its partials `∂/∂z_k`, with `max(0, max z)` taken out (e^z of
/// a large exponent would overflow even in f64).
fn softplus_lse(z: &[f64]) -> (f64, Vec<f64>) {
    let m = z.iter().copied().fold(0.0f64, f64::max);
    let den = (-m).exp() + z.iter().map(|v| (v - m).exp()).sum::<f64>();
    (m + den.ln(), z.iter().map(|v| (v - m).exp() / den).collect())
}

/// The multi-similarity loss of similarities `[n, m]` ([`MsGeom`]): the mean over rows with
/// positives of `(1/α) log(1 + Σ_p e^{−α(S_ip − λ)}) + (1/β) log(1 + Σ_n e^{β(S_in − λ)})`
/// over the kept pairs (mining: a positive below the hardest negative + ε, a negative above
/// the hardest positive − ε; no negative, no positive kept), and its gradient times `up`.
pub fn multi_similarity(x: &[f64], g: &MsGeom, up: f64) -> (f64, Vec<f64>) {
    let (n, m) = (g.ce.n, g.ce.m);
    let (a, b, base) = (g.alpha as f64, g.beta as f64, g.base as f64);
    let mut loss = 0.0;
    let mut dx = vec![0.0; x.len()];
    for i in 0..n {
        if g.ce.positives(i).is_empty() {
            continue;
        }
        let row = &x[i * m..(i + 1) * m];
        let of = |r: Role| (0..m).filter(move |&j| g.role(i, j) == r);
        let hardest_neg = of(Role::Negative).map(|j| row[j]).reduce(f64::max);
        let hardest_pos = of(Role::Positive).map(|j| row[j]).reduce(f64::min);
        let (pos, neg): (Vec<usize>, Vec<usize>) = match g.mining.map(f64::from) {
            None => (of(Role::Positive).collect(), of(Role::Negative).collect()),
            Some(e) => (
                of(Role::Positive).filter(|&j| hardest_neg.is_some_and(|h| row[j] - e < h)).collect(),
                of(Role::Negative).filter(|&j| hardest_pos.is_some_and(|h| row[j] + e > h)).collect(),
            ),
        };
        let zp: Vec<f64> = pos.iter().map(|&j| -a * (row[j] - base)).collect();
        let zn: Vec<f64> = neg.iter().map(|&j| b * (row[j] - base)).collect();
        let ((lp, sp), (ln, sn)) = (softplus_lse(&zp), softplus_lse(&zn));
        loss += lp / a + ln / b;
        let k = up / g.ce.counted as f64;
        // ∂(lp/α)/∂S = (1/α)·(∂lp/∂z)·(−α); ∂(ln/β)/∂S = (1/β)·(∂ln/∂z)·β
        pos.iter().zip(&sp).for_each(|(&j, s)| dx[i * m + j] = -k * s);
        neg.iter().zip(&sn).for_each(|(&j, s)| dx[i * m + j] = k * s);
    }
    (loss / g.ce.counted as f64, dx)
}
