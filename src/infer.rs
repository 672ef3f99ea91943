//! Inference with batch norm on running statistics: translating images and
//! describing them with a discriminator's fc1 features, in bounded batches.

use crate::error::Result;
use crate::nn::model::{Discriminator, Generator};
use crate::shape::Mode;
use crate::tape::Tape;
use crate::tensor::Tensor;

/// `g(x)`; x: `[N, C, H, W]` in [−1, 1] on the model's backend.
pub fn translate(g: &mut Generator, x: Tensor) -> Result<Tensor> {
    let mut t = Tape::new(x.backend());
    let v = t.input(x);
    let y = g.forward(&mut t, v, Mode::Eval)?;
    Ok(t.into_value(y))
}

/// fc1 features of `d`; x: `[N, C, H, W]` → `[N, F]`.
pub fn describe(d: &mut Discriminator, x: Tensor) -> Result<Tensor> {
    let mut t = Tape::new(x.backend());
    let v = t.input(x);
    let out = d.forward(&mut t, v, Mode::Eval)?;
    Ok(t.into_value(out.features))
}
