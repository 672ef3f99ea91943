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

/// Which generator (`--direction a2b|b2a`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Direction {
    /// `g_ab`: summer → winter.
    #[value(name = "a2b")]
    AToB,
    /// `g_ba`: winter → summer.
    #[value(name = "b2a")]
    BToA,
}

/// Which domain's discriminator describes (`--domain a|b`): `d_a` (summer) or `d_b` (winter).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Side {
    A,
    B,
}

impl Side {
    /// `a` or `b`, as the features file records it.
    pub fn name(self) -> &'static str {
        match self {
            Side::A => "a",
            Side::B => "b",
        }
    }
}

/// Translates every frame of `d` (in [−1, 1]) with the chosen generator, in batches;
/// returns `[N, C, H, W]` values in [−1, 1] on the host.
pub fn translate_all(gan: &mut crate::nn::model::Gan, dir: Direction, d: &crate::data::Domain) -> Result<Vec<f32>> {
    in_batches(gan, d, |gan, x| match dir {
        Direction::AToB => translate(&mut gan.g_ab, x),
        Direction::BToA => translate(&mut gan.g_ba, x),
    })
}

/// `f` of every frame of `d`, [`BATCH`] frames at a time on the model's backend, the results'
/// values concatenated on the host.
fn in_batches(
    gan: &mut crate::nn::model::Gan,
    d: &crate::data::Domain,
    mut f: impl FnMut(&mut crate::nn::model::Gan, Tensor) -> Result<Tensor>,
) -> Result<Vec<f32>> {
    let mut out = Vec::new();
    for start in (0..d.n).step_by(BATCH) {
        let idx: Vec<usize> = (start..(start + BATCH).min(d.n)).collect();
        let x = d.batch(&idx, gan.backend)?;
        out.extend(f(gan, x)?.to_vec()?);
    }
    Ok(out)
}

/// fc1 descriptors of every frame of `d` by `d_a` (`domain_a`) or `d_b`, in batches: `[N, F]`.
pub fn describe_all(gan: &mut crate::nn::model::Gan, domain_a: bool, d: &crate::data::Domain) -> Result<Vec<f32>> {
    in_batches(gan, d, |gan, x| describe(if domain_a { &mut gan.d_a } else { &mut gan.d_b }, x))
}

/// The place head's outputs ([`crate::nn::model::Discriminator::place_head`]) for every frame of
/// `d`, by `d_a`, in batches: `[N, P]`; an error when the model has no head.
pub fn place_all(gan: &mut crate::nn::model::Gan, d: &crate::data::Domain) -> Result<Vec<f32>> {
    in_batches(gan, d, |gan, x| {
        let mut t = Tape::new(x.backend());
        let v = t.input(x);
        let out = gan.d_a.forward(&mut t, v, Mode::Eval)?;
        let head = gan.d_a.place_head(&mut t, &out)?;
        Ok(t.into_value(head))
    })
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
    let mut shape = [0; 3];
    let out = in_batches(gan, d, |gan, x| {
        let disc = if domain_a { &mut gan.d_a } else { &mut gan.d_b };
        let mut t = Tape::new(x.backend());
        let v = t.input(x);
        let e = disc.encode(&mut t, v, Mode::Eval)?;
        let a = t.into_value(e[layer - 1]);
        shape.copy_from_slice(&a.shape()[1..]);
        Ok(a)
    })?;
    Ok((out, shape))
}

/// A folder's descriptors as `loopgan features` writes them: one safetensors file with
/// `features: [N, F]` (row i describes file `names[i]`), the model's config, and the
/// metadata `names` (a JSON list) and `domain` (`a` or `b`, the discriminator).
#[derive(Clone, Debug, PartialEq)]
pub struct FeaturesFile {
    pub names: Vec<String>,
    pub side: Side,
    /// F, the descriptor length.
    pub dim: usize,
    /// `[N, F]`, row-major.
    pub features: Vec<f32>,
}

impl FeaturesFile {
    /// Writes the file (atomically, as checkpoints are) with the model's `config`.
    pub fn save(&self, path: &std::path::Path, config: &serde_json::Value) -> Result<()> {
        if self.features.len() != self.names.len() * self.dim {
            return Err(crate::error::Error::Invalid(format!(
                "features: {} values for {} names of {} values",
                self.features.len(),
                self.names.len(),
                self.dim
            )));
        }
        let names = serde_json::to_string(&self.names).expect("a list of strings serialises");
        let meta = vec![("names".to_string(), names), ("domain".to_string(), self.side.name().to_string())];
        let tensors = [("features".to_string(), vec![self.names.len(), self.dim], self.features.clone())];
        crate::nn::checkpoint::save(path, &tensors, config, 0, &meta)
    }

    /// Reads a file [`FeaturesFile::save`] wrote; anything else is an error naming the file.
    pub fn load(path: &std::path::Path) -> Result<FeaturesFile> {
        let bad = |msg: String| crate::error::Error::File { path: path.display().to_string(), msg };
        let ck = crate::nn::checkpoint::load(path)?;
        let Some((shape, features)) = ck.tensors.get("features") else {
            return Err(bad("no `features` tensor: not a file written by `loopgan features`".into()));
        };
        let names: Vec<String> = ck
            .metadata
            .get("names")
            .and_then(|n| serde_json::from_str(n).ok())
            .ok_or_else(|| bad("metadata `names` is missing or not a JSON list of strings".into()))?;
        let side = match ck.metadata.get("domain").map(String::as_str) {
            Some("a") => Side::A,
            Some("b") => Side::B,
            other => return Err(bad(format!("metadata `domain` is {other:?}, expected \"a\" or \"b\""))),
        };
        match shape[..] {
            [n, dim] if n == names.len() => Ok(FeaturesFile { names, side, dim, features: features.clone() }),
            _ => Err(bad(format!("`features` has shape {shape:?} for {} names", names.len()))),
        }
    }
}

#[cfg(test)]
mod features_tests {
    use super::*;

    /// A features file reads back as written; a wrong row count is refused before writing,
    /// and a file without the metadata is an error that names it.
    #[test]
    fn a_features_file_round_trips_and_bad_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.safetensors");
        let f = FeaturesFile {
            names: vec!["a.png".into(), "sub/b.png".into(), "c.jpg".into()],
            side: Side::B,
            dim: 2,
            features: vec![0.5, -1.0, 2.0, 3.0, 1e-3, -0.0],
        };
        let config = serde_json::json!({"feature_dim": 2});
        f.save(&path, &config).unwrap();
        assert_eq!(FeaturesFile::load(&path).unwrap(), f);
        let short = FeaturesFile { features: vec![0.0; 5], ..f.clone() };
        assert!(short.save(&dir.path().join("g.safetensors"), &config).is_err());
        assert!(!dir.path().join("g.safetensors").exists());
        let other = dir.path().join("h.safetensors");
        crate::nn::checkpoint::save(&other, &[("features".into(), vec![1, 2], vec![1.0, 2.0])], &config, 0, &[])
            .unwrap();
        let e = FeaturesFile::load(&other).unwrap_err().to_string();
        assert!(e.contains("h.safetensors") && e.contains("names"), "{e}");
    }
}
