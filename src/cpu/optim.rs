//! Optimizer updates on the CPU, in place.
//!
//! Adam's update is a `multiversion!` kernel (its square roots and divisions run the
//! widest vector path; both are exactly rounded, so every copy gives the same bits).

use super::simd::multiversion;
use crate::shape::AdamStep;
use rayon::prelude::*;

/// One Adam step: `g' = g + wd·w; m = β1·m + (1−β1)·g'; v = β2·v + (1−β2)·g'²;
/// w −= lr·(m/bias1) / (√(v/bias2) + ε)`.
pub fn adam(w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: &AdamStep) {
    // one pass over the four arrays; small tensors (biases, batch-norm γ and β) on this
    // thread, where handing them to rayon costs more than the update
    if w.len() < SERIAL_BELOW {
        adam_chunk(w, g, m, v, *s);
    } else {
        w.par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK).zip(v.par_chunks_mut(CHUNK)))
            .for_each(|((w, g), (m, v))| adam_chunk(w, g, m, v, *s));
    }
}

multiversion! {
    /// [`adam`] over one chunk of the four arrays.
    fn adam_chunk / adam_chunk_on(w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamStep) {
        for ((w, &g), (m, v)) in w.iter_mut().zip(g).zip(m.iter_mut().zip(v.iter_mut())) {
            let g = g + s.weight_decay * *w;
            *m = s.beta1 * *m + (1.0 - s.beta1) * g;
            *v = s.beta2 * *v + (1.0 - s.beta2) * g * g;
            let mh = *m / s.bias1;
            let vh = *v / s.bias2;
            *w -= s.lr * mh / (vh.sqrt() + s.eps);
        }
    }
}

/// Elements below which an optimizer update runs on the calling thread.
const SERIAL_BELOW: usize = 1 << 14;
/// Elements per parallel task of an optimizer update.
const CHUNK: usize = 1 << 14;

/// Plain SGD: `w −= lr·(g + wd·w)`.
pub fn sgd(w: &mut [f32], g: &[f32], lr: f32, weight_decay: f32) {
    w.par_iter_mut().zip(g).for_each(|(w, &g)| *w -= lr * (g + weight_decay * *w));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// Every compiled copy of the Adam update gives the scalar formula's bits (weight
    /// decay on and off), at lengths below, at and past the vector widths; a large rate, so
    /// a last-bit difference in the step reaches the weights.
    #[test]
    fn every_isa_copy_gives_the_formulas_bits() {
        for len in LENGTHS {
            let f = |seed: usize, scale: f32| -> Vec<f32> { values(len, seed).iter().map(|v| v * scale).collect() };
            let (w, g, m) = (f(1, 1.0), f(2, 0.3), f(3, 0.01));
            let v: Vec<f32> = f(4, 0.001).iter().map(|v| v.abs()).collect();
            for weight_decay in [0.0f32, 1e-4] {
                let s =
                    AdamStep { lr: 0.5, beta1: 0.5, beta2: 0.999, eps: 1e-8, weight_decay, bias1: 0.75, bias2: 0.002 };
                let (mut w0, mut m0, mut v0) = (w.clone(), m.clone(), v.clone());
                for i in 0..len {
                    let g = g[i] + s.weight_decay * w0[i];
                    m0[i] = s.beta1 * m0[i] + (1.0 - s.beta1) * g;
                    v0[i] = s.beta2 * v0[i] + (1.0 - s.beta2) * g * g;
                    w0[i] -= s.lr * (m0[i] / s.bias1) / ((v0[i] / s.bias2).sqrt() + s.eps);
                }
                for isa in Isa::available() {
                    let (mut w1, mut m1, mut v1) = (w.clone(), m.clone(), v.clone());
                    adam_chunk_on(isa, &mut w1, &g, &mut m1, &mut v1, s);
                    let got = (bits(&w1), bits(&m1), bits(&v1));
                    assert!(got == (bits(&w0), bits(&m0), bits(&v0)), "{} path differs at length {len}", isa.name());
                }
            }
        }
    }
}
