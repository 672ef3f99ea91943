//! Seeded initialisation (DCGAN: conv and linear weights N(0, 0.02), batch-norm γ
//! N(1, 0.02) and β 0, biases 0). Values are drawn on the host and
//! then placed on the backend, so one seed gives the same weights on both.

use crate::error::Result;
use crate::tensor::{Backend, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A seeded source of initial values.
pub struct Init {
    rng: ChaCha8Rng,
    backend: Backend,
}

impl Init {
    pub fn new(seed: u64, backend: Backend) -> Self {
        Init { rng: ChaCha8Rng::seed_from_u64(seed), backend }
    }

    /// Values drawn from N(mean, std²).
    pub fn normal(&mut self, shape: &[usize], mean: f32, std: f32) -> Result<Tensor> {
        let dist = Normal::new(mean, std).map_err(|e| crate::Error::Invalid(format!("normal({mean}, {std}): {e}")))?;
        let n = shape.iter().product();
        Tensor::new(shape, (0..n).map(|_| dist.sample(&mut self.rng)).collect(), self.backend)
    }

    /// A constant tensor.
    pub fn constant(&self, shape: &[usize], v: f32) -> Result<Tensor> {
        Tensor::new(shape, vec![v; shape.iter().product()], self.backend)
    }

    /// DCGAN conv / linear weights: N(0, 0.02).
    pub fn weight(&mut self, shape: &[usize]) -> Result<Tensor> {
        self.normal(shape, 0.0, 0.02)
    }

    /// DCGAN batch-norm γ: N(1, 0.02).
    pub fn bn_gamma(&mut self, c: usize) -> Result<Tensor> {
        self.normal(&[c], 1.0, 0.02)
    }
}
