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

/// Images per inference batch: bounds device memory whatever the folder's size.
pub const BATCH: usize = 64;

/// Which generator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Direction {
    /// `g_ab`: summer → winter.
    AToB,
    /// `g_ba`: winter → summer.
    BToA,
}

/// Translates every frame of `d` (in [−1, 1]) with the chosen generator, in batches;
/// returns `[N, C, H, W]` values in [−1, 1] on the host.
pub fn translate_all(gan: &mut crate::nn::model::Gan, dir: Direction, d: &crate::data::Domain) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(d.data.len());
    for start in (0..d.n).step_by(BATCH) {
        let idx: Vec<usize> = (start..(start + BATCH).min(d.n)).collect();
        let x = d.batch(&idx, gan.backend)?;
        let g = match dir {
            Direction::AToB => &mut gan.g_ab,
            Direction::BToA => &mut gan.g_ba,
        };
        out.extend(translate(g, x)?.to_vec()?);
    }
    Ok(out)
}

/// fc1 descriptors of every frame of `d` by `d_a` (`domain_a`) or `d_b`, in batches: `[N, F]`.
pub fn describe_all(gan: &mut crate::nn::model::Gan, domain_a: bool, d: &crate::data::Domain) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(d.n * gan.config.feature_dim);
    for start in (0..d.n).step_by(BATCH) {
        let idx: Vec<usize> = (start..(start + BATCH).min(d.n)).collect();
        let x = d.batch(&idx, gan.backend)?;
        let disc = if domain_a { &mut gan.d_a } else { &mut gan.d_b };
        out.extend(describe(disc, x)?.to_vec()?);
    }
    Ok(out)
}

/// Encoder activations of `d_a` (`domain_a`) or `d_b` at encoder layer `layer` (1..=4) for
/// every frame of `d`, in batches, with batch norm on running statistics: `[N, C_l, H_l, W_l]`
/// on the host, and that shape `[C_l, H_l, W_l]` (enc3 of a base-w model on H×W frames:
/// `[4w, H/8, W/8]`).
pub fn activations_all(
    gan: &mut crate::nn::model::Gan,
    domain_a: bool,
    layer: usize,
    d: &crate::data::Domain,
) -> Result<(Vec<f32>, [usize; 3])> {
    if !(1..=4).contains(&layer) {
        return Err(crate::error::Error::Invalid(format!("encoder layer must be 1..=4 (enc1..enc4), got {layer}")));
    }
    let mut out = Vec::new();
    let mut shape = [0; 3];
    for start in (0..d.n).step_by(BATCH) {
        let idx: Vec<usize> = (start..(start + BATCH).min(d.n)).collect();
        let x = d.batch(&idx, gan.backend)?;
        let disc = if domain_a { &mut gan.d_a } else { &mut gan.d_b };
        let mut t = Tape::new(x.backend());
        let v = t.input(x);
        let e = disc.encode(&mut t, v, Mode::Eval)?;
        let a = t.into_value(e[layer - 1]);
        shape.copy_from_slice(&a.shape()[1..]);
        out.extend(a.to_vec()?);
    }
    Ok((out, shape))
}
