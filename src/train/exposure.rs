//! Exposure augmentation of the training frames: a fraction of each batch's real frames, in
//! both domains, darkened toward black before anything sees them.
//!
//! Why: a season's training frames may hold no dark frame (tunnels and night are rare), so
//! its discriminator has never seen a dark real frame and the generator that feeds it is
//! pushed to paint a lit landscape over a dark input. Darkening real frames of both seasons
//! by the same law makes a dark frame real on both sides: the translation of a dark input
//! may then stay dark, and the cycle and structure terms ask it to. The frames are data,
//! not tape values: no gradient flows through the gain.
//!
//! A darkened frame `x ∈ [−1, 1]` becomes `g·(x + 1) − 1` (black stays black), with the
//! gain `g = 2^−s`, `s ~ U(`[`STOPS`]`)` stops of exposure.

use crate::data::Domain;
use crate::error::Result;
use crate::tensor::{Backend, Tensor};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The range of stops a darkened frame loses: gains 1/2 to 1/32 (a frame of mean grey 128
/// then has a mean of 4–64 grey levels, as Nordland's tunnels and night frames do).
pub const STOPS: (f32, f32) = (1.0, 5.0);

/// The frames of `domain` at `idx` as a `[B, C, H, W]` tensor, each darkened with
/// probability `fraction` (0: the frames as they are).
pub fn batch(domain: &Domain, idx: &[usize], fraction: f32, rng: &mut impl Rng, backend: Backend) -> Result<Tensor> {
    let mut frames = domain.select(idx);
    darken(&mut frames, fraction, rng);
    Tensor::new(&[idx.len(), domain.shape[0], domain.shape[1], domain.shape[2]], frames.data, backend)
}

/// Darkens each frame of `frames` with probability `fraction` (one draw per frame, then its
/// gain), in place.
pub fn darken(frames: &mut Domain, fraction: f32, rng: &mut impl Rng) {
    if fraction <= 0.0 || frames.n == 0 {
        return;
    }
    let len = frames.data.len() / frames.n;
    for frame in frames.data.chunks_mut(len) {
        if rng.gen::<f32>() < fraction {
            let g = (-rng.gen_range(STOPS.0..STOPS.1)).exp2();
            frame.iter_mut().for_each(|v| *v = g * (*v + 1.0) - 1.0);
        }
    }
}

/// The rng of step `step`'s darkening draws: a pure function of (seed, step), so a resumed
/// run draws what it would have.
pub fn rng(seed: u64, step: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ step.wrapping_mul(0x9FB2_1C65_1E98_DF25) ^ 0xE4)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize) -> Domain {
        let shape = [2, 3, 5];
        let data = (0..n * 30).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
        Domain { data, n, shape }
    }

    /// Off leaves every value; on, a darkened frame is `g·(x + 1) − 1` with one gain in the
    /// stated range for the whole frame, black stays black, and about `fraction` of the
    /// frames are darkened.
    #[test]
    fn darkened_frames_keep_black_and_one_gain_in_range() {
        let x = frames(400);
        let mut same = x.clone();
        darken(&mut same, 0.0, &mut rng(1, 0));
        assert_eq!(same.data, x.data);
        let mut d = x.clone();
        darken(&mut d, 0.25, &mut rng(1, 0));
        let (lo, hi) = ((-STOPS.1).exp2(), (-STOPS.0).exp2());
        let mut darkened = 0;
        for (f, g) in x.data.chunks(30).zip(d.data.chunks(30)) {
            if f == g {
                continue;
            }
            darkened += 1;
            // the gain from the frame's brightest cell, then every cell against it
            let k = (0..30).max_by(|&i, &j| f[i].total_cmp(&f[j])).unwrap();
            let gain = (g[k] + 1.0) / (f[k] + 1.0);
            assert!((lo..=hi).contains(&gain), "gain {gain} outside [{lo}, {hi}]");
            for (u, v) in f.iter().zip(g) {
                let want = gain * (u + 1.0) - 1.0;
                assert!((v - want).abs() <= 1e-6 + 1e-6 * want.abs(), "{v} vs {want}");
            }
        }
        // 100 expected of 400; a binomial's 5 σ is ±43
        assert!((57..=143).contains(&darkened), "{darkened} of 400 darkened at 0.25");
        let mut black = Domain { data: vec![-1.0; 60], n: 2, shape: [2, 3, 5] };
        darken(&mut black, 1.0, &mut rng(3, 7));
        assert!(black.data.iter().all(|&v| v == -1.0));
        // the same (seed, step) draws the same frames
        let mut again = x.clone();
        darken(&mut again, 0.25, &mut rng(1, 0));
        assert_eq!(again.data, d.data);
    }
}
