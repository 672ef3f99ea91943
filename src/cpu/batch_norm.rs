//! Batch normalisation over `x: [n, c, hw]` on the CPU.
//!
//! One parallel task per channel does all of that channel's work while its planes are in
//! the core's cache: forward, the statistics (two passes in f64 — mean, then squared
//! deviations — so an input with a large mean keeps its variance) and the normalisation
//! (+ activation); backward, the two sums and the input gradient. The f64 sums run in
//! eight lanes in a fixed order ([`Sum8`]), compiled for the widest vector path
//! (`multiversion!`): the order depends on the shape alone, so results do not depend
//! on the thread count. `saved` holds per channel the mean and 1/σ that normalised the
//! input: `[2·c]` as `[mean_0, invstd_0, mean_1, …]`.

use super::simd::{multiversion, planes_by_channel, Sum8, SUM_LANES};
use crate::shape::{BatchNorm2d, BnGeom, Mode};
use rayon::prelude::*;

/// Eight values of `p` from `j` on, widened.
#[inline(always)]
fn wide8(p: &[f32], j: usize) -> [f64; SUM_LANES] {
    let v: &[f32; SUM_LANES] = p[j..j + SUM_LANES].try_into().expect("eight values");
    v.map(|v| v as f64)
}

multiversion! {
    /// Channel `ch` of `x: [n, c, hw]`, forward: its batch mean and biased variance in f64
    /// (`train`; else the given running ones), then its planes of `out` (one slice per image)
    /// normalised with γ, β and, with `slope`, leaky ReLU. Returns (mean, var) in f64.
    fn forward_channel / forward_channel_on(
        x: &[f32],
        c: usize,
        ch: usize,
        hw: usize,
        train: bool,
        running: (f64, f64),
        eps: f64,
        gamma: f32,
        beta: f32,
        slope: Option<f32>,
        out: &mut [&mut [f32]],
    ) -> (f64, f64) {
        let plane = |i: usize| &x[(i * c + ch) * hw..][..hw];
        let m = (out.len() * hw) as f64;
        let (mean, var) = if train {
            let mut s = Sum8::default();
            for i in 0..out.len() {
                let p = plane(i);
                s.add_run(hw, |j| wide8(p, j), |j| p[j] as f64);
            }
            let mean = s.total() / m;
            let mut q = Sum8::default();
            for i in 0..out.len() {
                let p = plane(i);
                q.add_run(hw, |j| wide8(p, j).map(|v| (v - mean) * (v - mean)), |j| (p[j] as f64 - mean).powi(2));
            }
            (mean, q.total() / m)
        } else {
            running
        };
        let (mean32, inv) = (mean as f32, (1.0 / (var + eps).sqrt()) as f32);
        let (scale, shift) = (inv * gamma, beta);
        for (i, o) in out.iter_mut().enumerate() {
            let p = plane(i);
            match slope {
                None => o.iter_mut().zip(p).for_each(|(y, &x)| *y = (x - mean32) * scale + shift),
                Some(a) => o.iter_mut().zip(p).for_each(|(y, &x)| {
                    let v = (x - mean32) * scale + shift;
                    *y = if v > 0.0 { v } else { a * v };
                }),
            }
        }
        (mean, var)
    }
}

/// Batch norm forward, then leaky ReLU with `slope` when given: `y: [n, c, hw]` and the
/// statistics `saved: [2·c]`.
///
/// Train: batch mean and biased variance; `running_*` become
/// `(1 − momentum)·running + momentum·batch` with the unbiased variance.
/// Eval: the running statistics, left unchanged. `y = (x − mean)·(invstd·γ) + β` in f32,
/// then `y > 0 ? y : slope·y`: the same operations whether or not the activation is
/// fused, so the same bits as batch norm and leaky ReLU one after the other.
#[allow(clippy::too_many_arguments)]
pub fn forward(
    g: &BnGeom,
    x: &[f32],
    running_mean: &mut [f32],
    running_var: &mut [f32],
    p: &BatchNorm2d,
    mode: Mode,
    gamma: &[f32],
    beta: &[f32],
    slope: Option<f32>,
) -> (Vec<f32>, Vec<f32>) {
    // every channel writes its planes in full
    let mut y = super::pool::take(x.len());
    let train = mode == Mode::Train;
    let (rm, rv) = (&*running_mean, &*running_var);
    let per_channel: Vec<(f64, f64)> = planes_by_channel(&mut y, g.c, g.hw)
        .into_par_iter()
        .enumerate()
        .map(|(ch, mut out)| {
            let running = (rm[ch] as f64, rv[ch] as f64);
            forward_channel(x, g.c, ch, g.hw, train, running, p.eps as f64, gamma[ch], beta[ch], slope, &mut out)
        })
        .collect();
    let m = g.count() as f64;
    let mut saved = vec![0.0f32; 2 * g.c];
    for (c, &(mean, var)) in per_channel.iter().enumerate() {
        saved[2 * c] = mean as f32;
        saved[2 * c + 1] = (1.0 / (var + p.eps as f64).sqrt()) as f32;
        if train {
            let mo = p.momentum as f64;
            running_mean[c] = ((1.0 - mo) * running_mean[c] as f64 + mo * mean) as f32;
            let unbiased = var * m / (m - 1.0);
            running_var[c] = ((1.0 - mo) * running_var[c] as f64 + mo * unbiased) as f32;
        }
    }
    (y, saved)
}

/// Gradients `(dx, dγ, dβ)` of batch norm given upstream `dy`.
///
/// Train: `dx = γ·invstd·(dy − mean(dy) − x̂·mean(dy·x̂))`; eval: `dx = γ·invstd·dy`
/// (the running statistics are constants).
pub fn backward(
    g: &BnGeom,
    x: &[f32],
    dy: &[f32],
    saved: &[f32],
    gamma: &[f32],
    mode: Mode,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    backward_act(g, x, dy, None, saved, gamma, mode)
}

multiversion! {
    /// Channel `ch`, backward: Σ dy' and Σ dy'·x̂ in f64 (dy' the upstream gradient through
    /// the activation when `act` is given), then the channel's planes of `dx`. Returns the
    /// two sums.
    fn backward_channel / backward_channel_on(
        x: &[f32],
        dy: &[f32],
        act: Option<(&[f32], f32)>,
        c: usize,
        ch: usize,
        hw: usize,
        train: bool,
        saved: (f32, f32),
        gamma: f32,
        dx: &mut [&mut [f32]],
    ) -> (f64, f64) {
        let at = (c, ch, hw);
        match act {
            Some((y, a)) => channel_backward::<true>(x, dy, y, a, at, train, saved, gamma, dx),
            None => channel_backward::<false>(x, dy, dy, 1.0, at, train, saved, gamma, dx),
        }
    }
}

/// Values of dy' [`channel_backward`] computes at a time (a multiple of [`SUM_LANES`]).
const BLOCK: usize = 256;
const _: () = assert!(BLOCK.is_multiple_of(SUM_LANES), "a block's lanes must line up with the plane's");

/// The upstream gradient through the leaky ReLU whose output is `y` when `ACT`
/// (`y > 0 ? dy : slope·dy`; for slope ≥ 0, `y > 0` exactly when its input is), else `dy`.
#[inline(always)]
fn grad<const ACT: bool>(dy: f32, y: f32, slope: f32) -> f32 {
    if !ACT || y > 0.0 {
        dy
    } else {
        slope * dy
    }
}

/// [`backward_channel`] for channel `ch` of `x`, `dy` and `y: [n, c, hw]`, through the
/// leaky ReLU of `slope` whose output is `y` when `ACT` (else `y` is not read), computed
/// on the fly in both passes instead of stored.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn channel_backward<const ACT: bool>(
    x: &[f32],
    dy: &[f32],
    y: &[f32],
    slope: f32,
    (c, ch, hw): (usize, usize, usize),
    train: bool,
    (mean, inv): (f32, f32),
    gamma: f32,
    dx: &mut [&mut [f32]],
) -> (f64, f64) {
    let mean64 = mean as f64;
    let at = |i: usize| (i * c + ch) * hw;
    let (mut s_dy, mut s_dyx) = (Sum8::default(), Sum8::default());
    // dy' for a block of a plane at a time, as a plain loop (which the compiler vectorizes;
    // computed lane by lane inside the f64 sums, it stayed scalar), then both sums over it
    let mut g = [0.0f32; BLOCK];
    for i in 0..dx.len() {
        let o = at(i);
        let (xp, dp, yp) = (&x[o..][..hw], &dy[o..][..hw], &y[o..][..hw]);
        for start in (0..hw).step_by(BLOCK) {
            let len = BLOCK.min(hw - start);
            let (xb, db, yb) = (&xp[start..][..len], &dp[start..][..len], &yp[start..][..len]);
            for ((g, &d), &y) in g.iter_mut().zip(db).zip(yb) {
                *g = grad::<ACT>(d, y, slope);
            }
            // BLOCK is a multiple of the lane count: only a plane's last block has a tail,
            // so the lanes get what one run over the plane would give them; one loop per
            // sum (both in one loop, the compiler left them scalar)
            let g = &g[..len];
            s_dy.add_run(len, |j| wide8(g, j), |j| g[j] as f64);
            s_dyx.add_run(
                len,
                |j| {
                    let (d, xv) = (wide8(g, j), wide8(xb, j));
                    std::array::from_fn(|l| d[l] * (xv[l] - mean64))
                },
                |j| g[j] as f64 * (xb[j] as f64 - mean64),
            );
        }
    }
    let (sdy, sdyx) = (s_dy.total(), s_dyx.total() * inv as f64);
    let m = (dx.len() * hw) as f32;
    let (mdy, mdyx) = if train { ((sdy as f32) / m, (sdyx as f32) / m) } else { (0.0, 0.0) };
    let k = gamma * inv;
    for (i, d) in dx.iter_mut().enumerate() {
        let o = at(i);
        let (xp, dp, yp) = (&x[o..][..hw], &dy[o..][..hw], &y[o..][..hw]);
        for (((d, &xv), &g), &yv) in d.iter_mut().zip(xp).zip(dp).zip(yp) {
            let xh = (xv - mean) * inv;
            *d = k * (grad::<ACT>(g, yv, slope) - mdy - xh * mdyx);
        }
    }
    (sdy, sdyx)
}

/// [`backward`] of batch norm followed by leaky ReLU: with `act = Some((y, slope))`, `y` the
/// activation's output, the upstream gradient is first `y > 0 ? dy : slope·dy` (the leaky
/// ReLU backward; for slope ≥ 0, `y > 0` exactly when its input is), computed on the fly
/// in both passes instead of stored: the same bits as the two backward ops in turn.
pub fn backward_act(
    g: &BnGeom,
    x: &[f32],
    dy: &[f32],
    act: Option<(&[f32], f32)>,
    saved: &[f32],
    gamma: &[f32],
    mode: Mode,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    // every channel writes its planes in full
    let mut dx = super::pool::take(x.len());
    let train = mode == Mode::Train;
    let sums: Vec<(f64, f64)> = planes_by_channel(&mut dx, g.c, g.hw)
        .into_par_iter()
        .enumerate()
        .map(|(ch, mut d)| {
            let s = (saved[2 * ch], saved[2 * ch + 1]);
            backward_channel(x, dy, act, g.c, ch, g.hw, train, s, gamma[ch], &mut d)
        })
        .collect();
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (dx, dgamma, dbeta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;

    /// Every compiled copy of the per-channel kernels gives the scalar copy's bits (the
    /// `multiversion!` promise), with and without the activation, in train and eval mode,
    /// at plane sizes below, at and past the eight-lane width and [`BLOCK`].
    #[test]
    fn every_isa_copy_gives_the_same_bits() {
        for (n, c, hw) in [(1, 1, 1), (3, 2, 7), (2, 3, 8), (5, 2, 37), (4, 1, 64), (2, 2, 300), (1, 1, 2 * BLOCK)] {
            let fill = |seed: usize| -> Vec<f32> {
                (0..n * c * hw).map(|i| ((i * 7919 + seed * 131) % 211) as f32 / 37.0 - 2.5).collect()
            };
            let (x, dy) = (fill(1), fill(2));
            let y: Vec<f32> = fill(3).iter().map(|v| v - 0.3).collect();
            for train in [true, false] {
                for slope in [None, Some(0.2f32)] {
                    let run = |isa: Isa| {
                        let mut out = vec![0.0f32; x.len()];
                        let mut dx = vec![0.0f32; x.len()];
                        let (mut stats, mut sums) = (Vec::new(), Vec::new());
                        for (ch, mut o) in planes_by_channel(&mut out, c, hw).into_iter().enumerate() {
                            let r = (0.25 * ch as f64, 1.5);
                            stats
                                .push(forward_channel_on(isa, &x, c, ch, hw, train, r, 1e-5, 1.1, -0.2, slope, &mut o));
                        }
                        let act = slope.map(|a| (&y[..], a));
                        for (ch, mut d) in planes_by_channel(&mut dx, c, hw).into_iter().enumerate() {
                            let s = (0.1 + ch as f32, 0.7);
                            sums.push(backward_channel_on(isa, &x, &dy, act, c, ch, hw, train, s, 0.9, &mut d));
                        }
                        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                        let bits64 =
                            |v: &[(f64, f64)]| v.iter().map(|v| (v.0.to_bits(), v.1.to_bits())).collect::<Vec<_>>();
                        (bits(&out), bits(&dx), bits64(&stats), bits64(&sums))
                    };
                    let want = run(Isa::Scalar);
                    for isa in Isa::available() {
                        assert!(
                            run(isa) == want,
                            "{} path differs from scalar at [{n}, {c}, {hw}] train {train} slope {slope:?}",
                            isa.name()
                        );
                    }
                }
            }
        }
    }

    /// The backward's sums, taken a [`BLOCK`] of dy' at a time, are the bits of one
    /// [`Sum8::add_run`] over each whole plane (the order the lanes are defined by): at plane
    /// sizes below, at and past a block, with a tail in the last block or none.
    #[test]
    fn blocked_sums_are_one_run_over_each_plane() {
        for (n, c, hw) in [(3, 2, 7), (2, 3, BLOCK), (2, 2, BLOCK + 44), (1, 2, 3 * BLOCK + 5)] {
            let fill = |seed: usize| -> Vec<f32> {
                (0..n * c * hw).map(|i| ((i * 7919 + seed * 131) % 211) as f32 / 37.0 - 2.5).collect()
            };
            let (x, dy, y) = (fill(1), fill(2), fill(3));
            for slope in [None, Some(0.2f32)] {
                let act = slope.map(|a| (&y[..], a));
                let mut dx = vec![0.0f32; x.len()];
                for (ch, mut d) in planes_by_channel(&mut dx, c, hw).into_iter().enumerate() {
                    let mean = 0.1 * ch as f32;
                    let got = backward_channel_on(Isa::Scalar, &x, &dy, act, c, ch, hw, true, (mean, 0.7), 0.9, &mut d);
                    let g = |v: f32, yv: f32| match slope {
                        Some(a) if yv <= 0.0 => a * v,
                        _ => v,
                    };
                    let (mut s_dy, mut s_dyx) = (Sum8::default(), Sum8::default());
                    for i in 0..n {
                        let o = (i * c + ch) * hw;
                        let (xp, dp, yp) = (&x[o..][..hw], &dy[o..][..hw], &y[o..][..hw]);
                        let lane = |j: usize| g(dp[j], yp[j]) as f64;
                        s_dy.add_run(hw, |j| std::array::from_fn(|l| lane(j + l)), lane);
                        let term = |j: usize| lane(j) * (xp[j] as f64 - mean as f64);
                        s_dyx.add_run(hw, |j| std::array::from_fn(|l| term(j + l)), term);
                    }
                    let want = (s_dy.total(), s_dyx.total() * 0.7f32 as f64);
                    assert!(
                        got.0.to_bits() == want.0.to_bits() && got.1.to_bits() == want.1.to_bits(),
                        "[{n}, {c}, {hw}] channel {ch} slope {slope:?}: sums {got:?}, one run per plane {want:?}"
                    );
                }
            }
        }
    }
}
