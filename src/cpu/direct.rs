//! Direct f64 loops: the reference for the reference.
//!
//! Textbook definitions with no im2col, no gemm and no cleverness, in f64 so
//! they can anchor finite differences. Tests and `loopgan audit --backend cpu`
//! check the fast CPU functions against these.

use crate::shape::{BnGeom, ConvGeom, Mode};

fn tap(g: &ConvGeom, o: usize, k: usize, size: usize) -> Option<usize> {
    let i = (o * g.stride + k) as isize - g.padding as isize;
    (i >= 0 && (i as usize) < size).then_some(i as usize)
}

/// Visits every (image index, out index, weight index) triple of a convolution.
fn for_each_tap(g: &ConvGeom, mut f: impl FnMut(usize, usize, usize)) {
    for n in 0..g.n {
        for co in 0..g.c_out {
            for oy in 0..g.ho {
                for ox in 0..g.wo {
                    let oi = ((n * g.c_out + co) * g.ho + oy) * g.wo + ox;
                    for ci in 0..g.c_in {
                        for ky in 0..g.kh {
                            let Some(iy) = tap(g, oy, ky, g.h) else { continue };
                            for kx in 0..g.kw {
                                let Some(ix) = tap(g, ox, kx, g.w) else { continue };
                                let ii = ((n * g.c_in + ci) * g.h + iy) * g.w + ix;
                                let wi = ((co * g.c_in + ci) * g.kh + ky) * g.kw + kx;
                                f(ii, oi, wi);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Convolution forward: image `[n, c_in, h, w]`, weight `[c_out, c_in, kh, kw]`, bias `[c_out]`.
pub fn conv_forward(g: &ConvGeom, image: &[f64], weight: &[f64], bias: Option<&[f64]>) -> Vec<f64> {
    let plane = g.ho * g.wo;
    let mut out: Vec<f64> =
        (0..g.n * g.c_out * plane).map(|i| bias.map_or(0.0, |b| b[(i / plane) % g.c_out])).collect();
    for_each_tap(g, |ii, oi, wi| out[oi] += image[ii] * weight[wi]);
    out
}

/// Convolution backward-data: out-side `[n, c_out, ho, wo]` → image-side `[n, c_in, h, w]`,
/// plus an optional image-side bias `[c_in]` (the transposed convolution's bias).
pub fn conv_backward_data(g: &ConvGeom, out: &[f64], weight: &[f64], bias: Option<&[f64]>) -> Vec<f64> {
    let plane = g.h * g.w;
    let mut image: Vec<f64> =
        (0..g.n * g.c_in * plane).map(|i| bias.map_or(0.0, |b| b[(i / plane) % g.c_in])).collect();
    for_each_tap(g, |ii, oi, wi| image[ii] += out[oi] * weight[wi]);
    image
}

/// Convolution backward-filter: image `[n, c_in, h, w]`, out-side gradient → `[c_out, c_in, kh, kw]`.
pub fn conv_backward_filter(g: &ConvGeom, image: &[f64], out: &[f64]) -> Vec<f64> {
    let mut dw = vec![0.0; g.c_out * g.k()];
    for_each_tap(g, |ii, oi, wi| dw[wi] += image[ii] * out[oi]);
    dw
}

/// Per-channel sums of `x: [n, c, plane]`.
pub fn channel_sum(x: &[f64], n: usize, c: usize, plane: usize) -> Vec<f64> {
    let mut s = vec![0.0; c];
    for (i, v) in x.iter().enumerate().take(n * c * plane) {
        s[(i / plane) % c] += v;
    }
    s
}

/// Batch-norm outputs of [`batch_norm`]: `y` and the new running statistics.
pub struct BnOut {
    pub y: Vec<f64>,
    pub running_mean: Vec<f64>,
    pub running_var: Vec<f64>,
}

/// Batch norm (PyTorch semantics) with the statistics computed from their definition.
#[allow(clippy::too_many_arguments)]
pub fn batch_norm(
    g: &BnGeom,
    x: &[f64],
    gamma: &[f64],
    beta: &[f64],
    running_mean: &[f64],
    running_var: &[f64],
    eps: f64,
    momentum: f64,
    mode: Mode,
) -> BnOut {
    let m = g.count() as f64;
    let idx = |n: usize, c: usize, j: usize| (n * g.c + c) * g.hw + j;
    let mut out =
        BnOut { y: vec![0.0; x.len()], running_mean: running_mean.to_vec(), running_var: running_var.to_vec() };
    for c in 0..g.c {
        let vals: Vec<f64> =
            (0..g.n).flat_map(|n| (0..g.hw).map(move |j| (n, j))).map(|(n, j)| x[idx(n, c, j)]).collect();
        let (mean, var) = match mode {
            Mode::Train => {
                let mean = vals.iter().sum::<f64>() / m;
                (mean, vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / m)
            }
            Mode::Eval => (running_mean[c], running_var[c]),
        };
        if mode == Mode::Train {
            out.running_mean[c] = (1.0 - momentum) * running_mean[c] + momentum * mean;
            out.running_var[c] = (1.0 - momentum) * running_var[c] + momentum * var * m / (m - 1.0);
        }
        for n in 0..g.n {
            for j in 0..g.hw {
                let i = idx(n, c, j);
                out.y[i] = (x[i] - mean) / (var + eps).sqrt() * gamma[c] + beta[c];
            }
        }
    }
    out
}

/// Leaky ReLU forward.
pub fn leaky_relu(x: &[f64], slope: f64) -> Vec<f64> {
    x.iter().map(|&v| if v > 0.0 { v } else { slope * v }).collect()
}

/// Leaky ReLU backward, derivative `slope` at 0.
pub fn leaky_relu_backward(x: &[f64], dy: &[f64], slope: f64) -> Vec<f64> {
    x.iter().zip(dy).map(|(&v, &d)| if v > 0.0 { d } else { slope * d }).collect()
}

/// Batch-norm gradients `(dx, dγ, dβ)` in f64 from the textbook formula
/// (train: through the batch statistics; eval: the running ones are constants).
pub fn batch_norm_backward(
    g: &BnGeom,
    x: &[f64],
    dy: &[f64],
    gamma: &[f64],
    stats: &[(f64, f64)],
    eps: f64,
    mode: Mode,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let m = g.count() as f64;
    let idx = |n: usize, c: usize, j: usize| (n * g.c + c) * g.hw + j;
    let (mut dx, mut dgamma, mut dbeta) = (vec![0.0; x.len()], vec![0.0; g.c], vec![0.0; g.c]);
    for c in 0..g.c {
        let (mean, var) = stats[c];
        let inv = 1.0 / (var + eps).sqrt();
        let all = || (0..g.n).flat_map(move |n| (0..g.hw).map(move |j| idx(n, c, j)));
        for i in all() {
            dbeta[c] += dy[i];
            dgamma[c] += dy[i] * (x[i] - mean) * inv;
        }
        for i in all() {
            let xh = (x[i] - mean) * inv;
            dx[i] = match mode {
                Mode::Train => gamma[c] * inv * (dy[i] - dbeta[c] / m - xh * dgamma[c] / m),
                Mode::Eval => gamma[c] * inv * dy[i],
            };
        }
    }
    (dx, dgamma, dbeta)
}

/// Per-channel (mean, biased variance) of `x: [n, c, hw]`.
pub fn channel_stats(g: &BnGeom, x: &[f64]) -> Vec<(f64, f64)> {
    let m = g.count() as f64;
    (0..g.c)
        .map(|c| {
            let vals: Vec<f64> = (0..g.n).flat_map(|n| x[(n * g.c + c) * g.hw..][..g.hw].iter().copied()).collect();
            let mean = vals.iter().sum::<f64>() / m;
            (mean, vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / m)
        })
        .collect()
}

/// Matrix product `c[m, n] = a[m, k]·b[k, n]`, row-major; `ta` / `tb` read `a` / `b` as
/// stored transposed (`[k, m]` / `[n, k]`), as `cpu::gemm::Mat::t` does.
pub fn matmul(a: &[f64], b: &[f64], (m, n, k): (usize, usize, usize), ta: bool, tb: bool) -> Vec<f64> {
    let at = |i: usize, p: usize| if ta { a[p * m + i] } else { a[i * k + p] };
    let bt = |p: usize, j: usize| if tb { b[j * k + p] } else { b[p * n + j] };
    let mut c = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            c[i * n + j] = (0..k).map(|p| at(i, p) * bt(p, j)).sum();
        }
    }
    c
}

/// Linear forward `y = x·Wᵀ + b`; x: `[n, i]`, w: `[o, i]`.
pub fn linear(x: &[f64], w: &[f64], b: Option<&[f64]>, n: usize, i: usize, o: usize) -> Vec<f64> {
    let mut y = vec![0.0; n * o];
    for r in 0..n {
        for c in 0..o {
            y[r * o + c] = b.map_or(0.0, |b| b[c]) + (0..i).map(|k| x[r * i + k] * w[c * i + k]).sum::<f64>();
        }
    }
    y
}

/// Linear gradients `(dx, dW, db)` for upstream `dy: [n, o]`.
pub fn linear_backward(
    x: &[f64],
    w: &[f64],
    dy: &[f64],
    n: usize,
    i: usize,
    o: usize,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut dx, mut dw, mut db) = (vec![0.0; n * i], vec![0.0; o * i], vec![0.0; o]);
    for r in 0..n {
        for c in 0..o {
            let g = dy[r * o + c];
            db[c] += g;
            for k in 0..i {
                dx[r * i + k] += g * w[c * i + k];
                dw[c * i + k] += g * x[r * i + k];
            }
        }
    }
    (dx, dw, db)
}

/// Mean-squared error and its gradient with respect to `a`, times `g`.
pub fn mse(a: &[f64], b: &[f64], g: f64) -> (f64, Vec<f64>) {
    let n = a.len() as f64;
    let loss = a.iter().zip(b).map(|(a, b)| (a - b).powi(2)).sum::<f64>() / n;
    (loss, a.iter().zip(b).map(|(a, b)| g * 2.0 * (a - b) / n).collect())
}

/// The logistic function in f64.
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Mean binary cross-entropy of logits `x` against targets `t`, from the definition
/// −t·log σ(x) − (1 − t)·log(1 − σ(x)) with log σ(x) = −softplus(−x) and
/// log(1 − σ(x)) = −softplus(x) (exact in f64 where 1 − σ(x) would round away),
/// and its gradient, times `g`.
pub fn bce_with_logits(x: &[f64], t: &[f64], g: f64) -> (f64, Vec<f64>) {
    let n = x.len() as f64;
    let softplus = |z: f64| z.max(0.0) + (-z.abs()).exp().ln_1p();
    let loss = x.iter().zip(t).map(|(&x, &t)| t * softplus(-x) + (1.0 - t) * softplus(x)).sum::<f64>() / n;
    (loss, x.iter().zip(t).map(|(&x, &t)| g * (sigmoid(x) - t) / n).collect())
}

/// Adam (PyTorch semantics) for `steps` steps with the same gradient `g`; returns (w, m, v).
#[allow(clippy::too_many_arguments)]
pub fn adam(
    w: &[f64],
    g: &[f64],
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    weight_decay: f64,
    steps: i32,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (mut w, mut m, mut v) = (w.to_vec(), vec![0.0; w.len()], vec![0.0; w.len()]);
    for t in 1..=steps {
        for i in 0..w.len() {
            let gi = g[i] + weight_decay * w[i];
            m[i] = beta1 * m[i] + (1.0 - beta1) * gi;
            v[i] = beta2 * v[i] + (1.0 - beta2) * gi * gi;
            let mh = m[i] / (1.0 - beta1.powi(t));
            let vh = v[i] / (1.0 - beta2.powi(t));
            w[i] -= lr * mh / (vh.sqrt() + eps);
        }
    }
    (w, m, v)
}
