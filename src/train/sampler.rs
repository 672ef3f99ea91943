//! Batches as shuffled passes without replacement over a folder (an epoch each), so that
//! with batch = folder size a step sees every image once.
//!
//! Sample k of the whole run is a pure function of (seed, k): pass ⌊k/N⌋ is a
//! permutation seeded by (seed, pass), so a resumed run draws exactly the batches
//! the uninterrupted run would have.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Draws batches from `n` items.
#[derive(Clone, Debug)]
pub struct Sampler {
    n: usize,
    seed: u64,
    /// The permutation of the current pass and its number.
    pass: Option<(u64, Vec<usize>)>,
}

impl Sampler {
    pub fn new(n: usize, seed: u64) -> Self {
        Sampler { n, seed, pass: None }
    }

    fn order(&mut self, pass: u64) -> &[usize] {
        if self.pass.as_ref().map(|p| p.0) != Some(pass) {
            let mut v: Vec<usize> = (0..self.n).collect();
            v.shuffle(&mut ChaCha8Rng::seed_from_u64(self.seed ^ pass.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
            self.pass = Some((pass, v));
        }
        &self.pass.as_ref().expect("just set").1
    }

    /// The indices of batch `step` (0-based) of size `batch`.
    pub fn batch(&mut self, step: u64, batch: usize) -> Vec<usize> {
        let n = self.n as u64;
        (0..batch as u64)
            .map(|j| {
                let k = step * batch as u64 + j;
                self.order(k / n)[(k % n) as usize]
            })
            .collect()
    }
}
