//! Textbook f64 loops for the augmentation, patch-normalisation, upsampling and L1
//! ops: the reference for the reference, as [`super::direct`] is for the others.
//!
//! They are written from the definitions, not from the fast code: adjoints are
//! scatters (each output adds into the input it came from) where the CPU backend
//! gathers, cutout tests the unclipped box, and means are recomputed per element.

/// `[N, C, H, W]`.
type Dims = [usize; 4];

fn at(d: Dims, n: usize, c: usize, i: usize, j: usize) -> usize {
    ((n * d[1] + c) * d[2] + i) * d[3] + j
}

/// Every index of `d` as `(n, c, i, j)`, row-major.
fn each(d: Dims) -> impl Iterator<Item = (usize, usize, usize, usize)> {
    let [n, c, h, w] = d;
    (0..n).flat_map(move |a| (0..c).flat_map(move |b| (0..h).flat_map(move |i| (0..w).map(move |j| (a, b, i, j)))))
}

/// The source of output `(i, j)` of a translation by `(dy, dx)`, if inside the frame.
fn source(d: Dims, i: usize, j: usize, dy: i32, dx: i32) -> Option<(usize, usize)> {
    let (si, sj) = (i as i64 - dy as i64, j as i64 - dx as i64);
    (si >= 0 && si < d[2] as i64 && sj >= 0 && sj < d[3] as i64).then_some((si as usize, sj as usize))
}

/// `y[n,c,i,j] = x[n,c,i−dy,j−dx]`, 0 outside.
pub fn translate(x: &[f64], d: Dims, shifts: &[(i32, i32)]) -> Vec<f64> {
    let mut y = vec![0.0; x.len()];
    for (n, c, i, j) in each(d) {
        if let Some((si, sj)) = source(d, i, j, shifts[n].0, shifts[n].1) {
            y[at(d, n, c, i, j)] = x[at(d, n, c, si, sj)];
        }
    }
    y
}

/// The adjoint of [`translate`], as a scatter: each `g` adds into the x it was read from.
pub fn translate_backward(g: &[f64], d: Dims, shifts: &[(i32, i32)]) -> Vec<f64> {
    let mut gx = vec![0.0; g.len()];
    for (n, c, i, j) in each(d) {
        if let Some((si, sj)) = source(d, i, j, shifts[n].0, shifts[n].1) {
            gx[at(d, n, c, si, sj)] += g[at(d, n, c, i, j)];
        }
    }
    gx
}

/// `y = x·mask`, mask 0 where `y0 ≤ i < y0 + hh` and `x0 ≤ j < x0 + ww`; self-adjoint.
pub fn cutout(x: &[f64], d: Dims, boxes: &[(i32, i32, usize, usize)]) -> Vec<f64> {
    let mut y = x.to_vec();
    for (n, c, i, j) in each(d) {
        let (y0, x0, hh, ww) = boxes[n];
        let (i, j) = (i as i64, j as i64);
        if i >= y0 as i64 && i < y0 as i64 + hh as i64 && j >= x0 as i64 && j < x0 as i64 + ww as i64 {
            y[at(d, n, c, i as usize, j as usize)] = 0.0;
        }
    }
    y
}

fn sample_means(x: &[f64], d: Dims) -> Vec<f64> {
    let chw = d[1] * d[2] * d[3];
    (0..d[0]).map(|n| x[n * chw..(n + 1) * chw].iter().sum::<f64>() / chw as f64).collect()
}

/// `y = c_n·(x − m_n) + m_n + b_n`, `m_n` the mean of sample n.
pub fn brightness_contrast(x: &[f64], d: Dims, b: &[f64], c: &[f64]) -> Vec<f64> {
    let chw = d[1] * d[2] * d[3];
    let m = sample_means(x, d);
    (0..x.len()).map(|k| c[k / chw] * (x[k] - m[k / chw]) + m[k / chw] + b[k / chw]).collect()
}

/// `gx_l = Σ_k g_k ∂y_k/∂x_l` with `∂y_k/∂x_l = c_n·δ_kl + (1 − c_n)/M` within sample n
/// of M values: `c_n·g_l + (1 − c_n)·mean_n(g)`.
pub fn brightness_contrast_backward(g: &[f64], d: Dims, c: &[f64]) -> Vec<f64> {
    let chw = d[1] * d[2] * d[3];
    let mg = sample_means(g, d);
    (0..g.len()).map(|l| c[l / chw] * g[l] + (1.0 - c[l / chw]) * mg[l / chw]).collect()
}

fn pixel_mean(x: &[f64], d: Dims, n: usize, i: usize, j: usize) -> f64 {
    (0..d[1]).map(|c| x[at(d, n, c, i, j)]).sum::<f64>() / d[1] as f64
}

/// `y = s_n·(x − μ) + μ`, μ the mean over channels of the pixel.
pub fn saturation(x: &[f64], d: Dims, s: &[f64]) -> Vec<f64> {
    let mut y = vec![0.0; x.len()];
    for (n, c, i, j) in each(d) {
        let mu = pixel_mean(x, d, n, i, j);
        y[at(d, n, c, i, j)] = s[n] * (x[at(d, n, c, i, j)] - mu) + mu;
    }
    y
}

/// `gx = Σ_c' g_c' ∂y_c'/∂x_c` with `∂y_c'/∂x_c = s·δ + (1 − s)/C` at each pixel.
pub fn saturation_backward(g: &[f64], d: Dims, s: &[f64]) -> Vec<f64> {
    let mut gx = vec![0.0; g.len()];
    for (n, c, i, j) in each(d) {
        gx[at(d, n, c, i, j)] = (0..d[1])
            .map(|c2| g[at(d, n, c2, i, j)] * (if c2 == c { s[n] } else { 0.0 } + (1.0 - s[n]) / d[1] as f64))
            .sum();
    }
    gx
}

/// The cell of `(i, j)`: `(y0, y1, x0, x1)`.
fn cell_of(d: Dims, patch: usize, i: usize, j: usize) -> (usize, usize, usize, usize) {
    let (y0, x0) = (i / patch * patch, j / patch * patch);
    (y0, (y0 + patch).min(d[2]), x0, (x0 + patch).min(d[3]))
}

/// (mean, 1/sqrt(σ² + eps), count) of the cell holding `(n, c, i, j)`.
fn cell_stats(
    x: &[f64],
    d: Dims,
    patch: usize,
    eps: f64,
    (n, c, i, j): (usize, usize, usize, usize),
) -> (f64, f64, f64) {
    let (y0, y1, x0, x1) = cell_of(d, patch, i, j);
    let vals: Vec<f64> =
        (y0..y1).flat_map(|a| (x0..x1).map(move |b| (a, b))).map(|(a, b)| x[at(d, n, c, a, b)]).collect();
    let m = vals.len() as f64;
    let mean = vals.iter().sum::<f64>() / m;
    let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / m;
    (mean, 1.0 / (var + eps).sqrt(), m)
}

/// Each `patch × patch` cell (smaller at the edges) to `(x − μ)/sqrt(σ² + eps)`.
pub fn patch_norm(x: &[f64], d: Dims, patch: usize, eps: f64) -> Vec<f64> {
    let mut y = vec![0.0; x.len()];
    for (n, c, i, j) in each(d) {
        let (mean, inv, _) = cell_stats(x, d, patch, eps, (n, c, i, j));
        y[at(d, n, c, i, j)] = (x[at(d, n, c, i, j)] - mean) * inv;
    }
    y
}

/// `gx_l = Σ_k g_k ∂y_k/∂x_l` over the cell, with the Jacobian of layer norm
/// `∂y_k/∂x_l = inv·(δ_kl − 1/M − x̂_k·x̂_l/M)`.
pub fn patch_norm_backward(x: &[f64], g: &[f64], d: Dims, patch: usize, eps: f64) -> Vec<f64> {
    let mut gx = vec![0.0; x.len()];
    for (n, c, i, j) in each(d) {
        let (mean, inv, m) = cell_stats(x, d, patch, eps, (n, c, i, j));
        let (y0, y1, x0, x1) = cell_of(d, patch, i, j);
        let l = at(d, n, c, i, j);
        let xl = (x[l] - mean) * inv;
        let mut s = 0.0;
        for a in y0..y1 {
            for b in x0..x1 {
                let k = at(d, n, c, a, b);
                let xk = (x[k] - mean) * inv;
                s += g[k] * inv * (if k == l { 1.0 } else { 0.0 } - 1.0 / m - xk * xl / m);
            }
        }
        gx[l] = s;
    }
    gx
}

/// `y[n,c,i,j] = x[n,c,⌊i/2⌋,⌊j/2⌋]` → `[N, C, 2H, 2W]`.
pub fn upsample_nearest2x(x: &[f64], d: Dims) -> Vec<f64> {
    let o = [d[0], d[1], 2 * d[2], 2 * d[3]];
    let mut y = vec![0.0; 4 * x.len()];
    for (n, c, i, j) in each(o) {
        y[at(o, n, c, i, j)] = x[at(d, n, c, i / 2, j / 2)];
    }
    y
}

/// The adjoint of [`upsample_nearest2x`], as a scatter; `g: [N, C, 2H, 2W]`, d the input's dims.
pub fn upsample_nearest2x_backward(g: &[f64], d: Dims) -> Vec<f64> {
    let o = [d[0], d[1], 2 * d[2], 2 * d[3]];
    let mut gx = vec![0.0; g.len() / 4];
    for (n, c, i, j) in each(o) {
        gx[at(d, n, c, i / 2, j / 2)] += g[at(o, n, c, i, j)];
    }
    gx
}

/// `(mean |a − b|, g·sign(a − b)/N)`, the sign 0 where a = b.
pub fn l1(a: &[f64], b: &[f64], g: f64) -> (f64, Vec<f64>) {
    let n = a.len() as f64;
    let y = a.iter().zip(b).map(|(a, b)| (a - b).abs()).sum::<f64>() / n;
    let sign = |d: f64| {
        if d > 0.0 {
            1.0
        } else if d < 0.0 {
            -1.0
        } else {
            0.0
        }
    };
    (y, a.iter().zip(b).map(|(a, b)| g * sign(a - b) / n).collect())
}
