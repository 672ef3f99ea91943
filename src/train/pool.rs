//! A pool of past fakes for the discriminators (Shrivastava et al. 2017; CycleGAN's
//! image pool, 50 images): the discriminator's fake batch mixes this step's
//! translations with earlier ones, so it cannot win by tracking only the
//! generator's latest state.
//!
//! Its draws are a pure function of (seed, step), so a resumed run draws as the
//! uninterrupted one would have; the stored images are not checkpointed (a resumed
//! run starts with an empty pool, as CycleGAN's does).

use crate::error::Result;
use crate::tensor::Tensor;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Up to `capacity` past fakes, one `[1, C, H, W]` tensor each, on the model's backend.
pub struct ImagePool {
    capacity: usize,
    seed: u64,
    images: Vec<Tensor>,
}

impl ImagePool {
    /// An empty pool; capacity 0 passes every batch through unchanged.
    pub fn new(capacity: usize, seed: u64) -> Self {
        ImagePool { capacity, seed, images: Vec::with_capacity(capacity) }
    }

    /// Images stored.
    pub fn len(&self) -> usize {
        self.images.len()
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// The batch the discriminator sees in place of `fakes: [B, C, H, W]`: image by image,
    /// while the pool fills, the new image (which is stored); once full, with probability ½
    /// a stored image (replaced by the new one), else the new one.
    pub fn query(&mut self, fakes: &Tensor, step: u64) -> Result<Tensor> {
        if self.capacity == 0 {
            return Ok(fakes.clone());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ step.wrapping_mul(0xD1B5_4A32_D192_ED03));
        let b = fakes.shape()[0];
        let mut chosen: Vec<Tensor> = Vec::with_capacity(b);
        for i in 0..b {
            let img = Tensor::gather_rows(&[(fakes, i, 1)])?;
            if self.images.len() < self.capacity {
                self.images.push(img.clone());
                chosen.push(img);
            } else if rng.gen_bool(0.5) {
                let j = rng.gen_range(0..self.capacity);
                chosen.push(std::mem::replace(&mut self.images[j], img));
            } else {
                chosen.push(img);
            }
        }
        let parts: Vec<(&Tensor, usize, usize)> = chosen.iter().map(|t| (t, 0, 1)).collect();
        Tensor::gather_rows(&parts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(base: f32, b: usize) -> Tensor {
        Tensor::from_vec(&[b, 1, 1, 2], (0..b).flat_map(|i| [base + i as f32, -(base + i as f32)]).collect()).unwrap()
    }

    #[test]
    fn fills_then_mixes_old_and_new_deterministically() {
        let mut p = ImagePool::new(4, 7);
        let first = p.query(&batch(0.0, 4), 0).unwrap();
        assert_eq!(first.to_vec().unwrap(), batch(0.0, 4).to_vec().unwrap(), "a filling pool returns the new images");
        assert_eq!(p.len(), 4);
        let mut q = ImagePool::new(4, 7);
        q.query(&batch(0.0, 4), 0).unwrap();
        let (mut old, mut new) = (0, 0);
        for step in 1..50 {
            let base = 100.0 * step as f32;
            let out = p.query(&batch(base, 4), step).unwrap().to_vec().unwrap();
            assert_eq!(out, q.query(&batch(base, 4), step).unwrap().to_vec().unwrap(), "same seed, same draws");
            for pair in out.chunks(2) {
                assert_eq!(pair[0], -pair[1], "images stay whole");
                if pair[0] >= base {
                    new += 1
                } else {
                    old += 1
                }
            }
        }
        assert!(old > 40 && new > 40, "about half old, half new: {old} old, {new} new");
        let mut off = ImagePool::new(0, 7);
        assert_eq!(off.query(&batch(3.0, 2), 5).unwrap().to_vec().unwrap(), batch(3.0, 2).to_vec().unwrap());
        assert!(off.is_empty());
    }
}
