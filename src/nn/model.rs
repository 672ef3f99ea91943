//! The coupled GANs: two generators with skip connections
//! (`g_ab`: A→B, `g_ba`: B→A) and two discriminators (`d_a`, `d_b`) whose fc1
//! output, before its activation, is the place descriptor.

use super::checkpoint::{self, Checkpoint};
use super::init::Init;
use super::layers::{BatchNorm, Conv, Linear};
use super::optim::Optimizer;
use super::store;
use crate::error::{Error, Result};
use crate::shape::Mode;
use crate::tape::Param;
use crate::tape::{Tape, Var};
use crate::tensor::{Backend, Tensor};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The model's sizes; stored as the checkpoint's `config` (unknown keys are ignored).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub image_channels: usize,
    pub image_height: usize,
    pub image_width: usize,
    /// w: the channel counts are w, 2w, 4w, 8w.
    pub base_channels: usize,
    /// F: the descriptor length (fc1's width).
    pub feature_dim: usize,
    /// P: the width of `d_a`'s place head ([`Discriminator::place_head`]; 0: no head, as in
    /// every checkpoint written before the head existed).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub place_dim: usize,
    /// The encoder layer whose flattened output the place head reads: 3 (enc3, `[4w, H/8,
    /// W/8]`) or 4 (enc4, `[8w, H/16, W/16]`, what fc1 reads; every checkpoint written before
    /// the choice existed).
    #[serde(default = "enc4", skip_serializing_if = "is_enc4")]
    pub place_layer: usize,
    /// Whether the place head reads its layer averaged over space (`[N, channels]`: one value
    /// per channel, the layout given up) instead of flattened (false in every checkpoint
    /// written before the choice existed).
    #[serde(default, skip_serializing_if = "is_false")]
    pub place_pool: bool,
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

fn enc4() -> usize {
    4
}

fn is_enc4(v: &usize) -> bool {
    *v == 4
}

/// The largest image side a model is built for: its activations at batch 64 stay within a
/// few GiB, and a larger request is a typo more often than a wish.
pub const MAX_SIDE: usize = 1024;
/// The longer side of the model [`ModelConfig::size_for_frames`] picks for frames larger than
/// it. Chosen by measurement (benches/ACCURACY.md): on a synthetic route of 128×64 colour
/// frames a 64×32 model scored higher on validation than one at the frames' own size (0.335
/// against 0.297, two seeds, the same 500 steps) in under a quarter of the time.
pub const MODEL_LONG_SIDE: usize = 64;
/// The largest base channel count w (the widest layer has 8w channels).
pub const MAX_BASE_CHANNELS: usize = 512;
/// The largest descriptor length F.
pub const MAX_FEATURE_DIM: usize = 65_536;

impl ModelConfig {
    /// A model of `channels` C, `(width, height)`, base channels w and descriptor length F
    /// without a place head (as every checkpoint written before the head existed); a training
    /// run's settings give it one where its place term needs it.
    pub const fn without_place_head(
        channels: usize,
        (width, height): (usize, usize),
        base_channels: usize,
        feature_dim: usize,
    ) -> ModelConfig {
        ModelConfig {
            image_channels: channels,
            image_height: height,
            image_width: width,
            base_channels,
            feature_dim,
            place_dim: 0,
            place_layer: 4,
            place_pool: false,
        }
    }

    /// Checks C ∈ {1, 3}, H and W positive multiples of 16, w ≥ 1, F ≥ 1.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(m));
        if ![1, 3].contains(&self.image_channels) {
            return bad(format!("image channels must be 1 (grey) or 3 (colour), got {}", self.image_channels));
        }
        for (what, v) in [("height", self.image_height), ("width", self.image_width)] {
            if v == 0 || v % 16 != 0 {
                return bad(format!("image {what} must be a positive multiple of 16 (four stride-2 layers), got {v}"));
            }
        }
        if self.image_height > MAX_SIDE || self.image_width > MAX_SIDE {
            return bad(format!(
                "image size {}x{} is above the largest loopgan trains ({MAX_SIDE}x{MAX_SIDE}); give a smaller --size \
                 (frames are resized to it)",
                self.image_width, self.image_height
            ));
        }
        if self.base_channels == 0 || self.feature_dim == 0 {
            return bad("base channels and feature dim must be at least 1".into());
        }
        if ![3, 4].contains(&self.place_layer) {
            return bad(format!("the place head reads enc3 or enc4 (place layer 3 or 4), got {}", self.place_layer));
        }
        if self.place_dim > MAX_FEATURE_DIM {
            return bad(format!("place dim {} must be at most {MAX_FEATURE_DIM}", self.place_dim));
        }
        if self.base_channels > MAX_BASE_CHANNELS || self.feature_dim > MAX_FEATURE_DIM {
            return bad(format!(
                "base channels {} and feature dim {} must be at most {MAX_BASE_CHANNELS} and {MAX_FEATURE_DIM}",
                self.base_channels, self.feature_dim
            ));
        }
        Ok(())
    }

    /// The model size that fits frames of native `(width, height)`: the frames' own size when
    /// both sides are multiples of 16 and neither exceeds [`MODEL_LONG_SIDE`] (Nordland's
    /// trimmed 64×32 trains at 64×32); otherwise the longer side scaled to it and both rounded
    /// to the nearest multiple of 16 (at least 16), keeping the aspect ratio.
    pub fn size_for_frames(width: usize, height: usize) -> (usize, usize) {
        let fits = width.max(height) <= MODEL_LONG_SIDE && width.min(height) > 0;
        if width.is_multiple_of(16) && height.is_multiple_of(16) && fits {
            return (width, height);
        }
        let long = width.max(height).max(1) as f64;
        let side = |v: usize| (((v as f64 * MODEL_LONG_SIDE as f64 / long) / 16.0).round() as usize).max(1) * 16;
        (side(width), side(height))
    }

    /// The image shape `[C, H, W]`.
    pub fn image_shape(&self) -> [usize; 3] {
        [self.image_channels, self.image_height, self.image_width]
    }

    /// The length of the flattened encoder output, 8w·H/16·W/16.
    pub fn flat_dim(&self) -> usize {
        self.layer_dim(4)
    }

    /// The length of encoder layer `l`'s flattened output (1..=4): `w·2^(l−1) · H/2^l · W/2^l`.
    pub fn layer_dim(&self, l: usize) -> usize {
        (self.base_channels << (l - 1)) * (self.image_height >> l) * (self.image_width >> l)
    }

    /// What the place head reads per frame: its layer's flattened length, or (pooled) its
    /// channel count `w·2^(l−1)`.
    pub fn place_in_dim(&self) -> usize {
        if self.place_pool {
            self.base_channels << (self.place_layer - 1)
        } else {
            self.layer_dim(self.place_layer)
        }
    }
}

/// enc1 = LReLU₀.₂(conv), enc2..enc4 = LReLU₀.₂(BN(conv)): C → w → 2w → 4w → 8w.
pub struct Encoder {
    convs: Vec<Conv>,
    bns: Vec<BatchNorm>,
}

impl Encoder {
    fn new(net: &str, cfg: &ModelConfig, init: &mut Init) -> Result<Self> {
        let w = cfg.base_channels;
        let ch = [cfg.image_channels, w, 2 * w, 4 * w, 8 * w];
        let mut convs = Vec::new();
        let mut bns = Vec::new();
        for i in 0..4 {
            let prefix = format!("{net}.enc{}", i + 1);
            convs.push(Conv::new(&prefix, ch[i], ch[i + 1], false, false, init)?);
            if i > 0 {
                bns.push(BatchNorm::new(&prefix, ch[i + 1], init)?);
            }
        }
        Ok(Encoder { convs, bns })
    }

    /// The four encoder outputs, largest first.
    fn forward(&mut self, tape: &mut Tape, x: Var, mode: Mode) -> Result<[Var; 4]> {
        let mut outs = Vec::with_capacity(4);
        let mut h = x;
        for i in 0..4 {
            h = self.convs[i].forward(tape, h)?;
            h = if i > 0 { self.bns[i - 1].forward_act(tape, h, mode, 0.2)? } else { tape.leaky_relu(h, 0.2)? };
            outs.push(h);
        }
        Ok([outs[0], outs[1], outs[2], outs[3]])
    }

    fn params(&self) -> Vec<Param> {
        let mut v: Vec<Param> = self.convs.iter().flat_map(Conv::params).collect();
        v.extend(self.bns.iter().flat_map(|b| [b.gamma.clone(), b.beta.clone()]));
        v
    }
}

/// A generator: the encoder, dec1..dec3 = ReLU(BN(convT)) + the encoder output of the
/// same size, out = tanh(convT + bias).
pub struct Generator {
    pub name: String,
    enc: Encoder,
    decs: Vec<Conv>,
    dec_bns: Vec<BatchNorm>,
    out: Conv,
}

impl Generator {
    pub fn new(name: &str, cfg: &ModelConfig, init: &mut Init) -> Result<Self> {
        let w = cfg.base_channels;
        let ch = [8 * w, 4 * w, 2 * w, w];
        let enc = Encoder::new(name, cfg, init)?;
        let mut decs = Vec::new();
        let mut dec_bns = Vec::new();
        for i in 0..3 {
            let prefix = format!("{name}.dec{}", i + 1);
            decs.push(Conv::new(&prefix, ch[i], ch[i + 1], true, false, init)?);
            dec_bns.push(BatchNorm::new(&prefix, ch[i + 1], init)?);
        }
        let out = Conv::new(&format!("{name}.dec4"), w, cfg.image_channels, true, true, init)?;
        Ok(Generator { name: name.into(), enc, decs, dec_bns, out })
    }

    /// x: `[N, C, H, W]` in [−1, 1] → the translation, same shape, in (−1, 1).
    pub fn forward(&mut self, tape: &mut Tape, x: Var, mode: Mode) -> Result<Var> {
        let e = self.enc.forward(tape, x, mode)?;
        let mut h = e[3];
        for i in 0..3 {
            h = self.decs[i].forward(tape, h)?;
            h = self.dec_bns[i].forward_act(tape, h, mode, 0.0)?;
            h = tape.add(h, e[2 - i])?;
        }
        let y = self.out.forward(tape, h)?;
        tape.tanh(y)
    }

    pub fn params(&self) -> Vec<Param> {
        let mut v = self.enc.params();
        v.extend(self.decs.iter().flat_map(Conv::params));
        v.extend(self.dec_bns.iter().flat_map(|b| [b.gamma.clone(), b.beta.clone()]));
        v.extend(self.out.params());
        v
    }

    fn bns_mut(&mut self) -> Vec<&mut BatchNorm> {
        self.enc.bns.iter_mut().chain(self.dec_bns.iter_mut()).collect()
    }

    fn bns(&self) -> Vec<&BatchNorm> {
        self.enc.bns.iter().chain(self.dec_bns.iter()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::ModelConfig;

    #[test]
    fn model_size_follows_the_frames() {
        assert_eq!(ModelConfig::size_for_frames(64, 32), (64, 32));
        assert_eq!(ModelConfig::size_for_frames(32, 48), (32, 48));
        assert_eq!(ModelConfig::size_for_frames(128, 128), (64, 64));
        assert_eq!(ModelConfig::size_for_frames(128, 64), (64, 32));
        assert_eq!(ModelConfig::size_for_frames(1920, 1080), (64, 32));
        assert_eq!(ModelConfig::size_for_frames(70, 30), (64, 32));
        assert_eq!(ModelConfig::size_for_frames(10, 200), (16, 64));
    }
}

/// A discriminator: the encoder, flattened, fc1 (the descriptor), LReLU₀.₂, fc2 (a logit);
/// `d_a` of a model with `place_dim` P > 0 also has a place head, a linear map of an encoder
/// output (`place_layer`, flattened or averaged over space) to P values, trained for place by
/// a contrastive loss.
pub struct Discriminator {
    pub name: String,
    enc: Encoder,
    fc1: Linear,
    fc2: Linear,
    place: Option<PlaceHead>,
}

/// `d_a`'s place head: the map, the encoder layer (3 or 4) it reads, and whether it reads
/// the layer averaged over space.
struct PlaceHead {
    head: Linear,
    layer: usize,
    pool: bool,
}

/// x `[N, C, H, W]` averaged over space → `[N, C]`: `[N·C, H·W]` times a constant column of
/// `1/(H·W)`, so that the tape's linear op gives the gradient.
fn spatial_mean(tape: &mut Tape, x: Var) -> Result<Var> {
    let s = tape.value(x).shape().to_vec();
    let (nc, hw) = (s[0] * s[1], s[2] * s[3]);
    let rows = tape.reshape(x, &[nc, hw])?;
    let w = tape.input(Tensor::new(&[1, hw], vec![1.0 / hw as f32; hw], tape.backend())?);
    let mean = tape.linear(rows, w, None)?;
    tape.reshape(mean, &[s[0], s[1]])
}

/// A discriminator's outputs.
#[derive(Clone, Copy, Debug)]
pub struct DiscOut {
    /// fc1 before its activation: the place descriptor `[N, F]`.
    pub features: Var,
    /// `[N, 1]`.
    pub logit: Var,
    /// What the place head reads, the flattened output of its layer (`[N, 8w·H/16·W/16]` for
    /// enc4, `[N, 4w·H/8·W/8]` for enc3) or its mean over space (`[N, 8w]`, `[N, 4w]`); None
    /// without a head.
    pub place_in: Option<Var>,
}

impl Discriminator {
    pub fn new(name: &str, cfg: &ModelConfig, init: &mut Init) -> Result<Self> {
        let enc = Encoder::new(name, cfg, init)?;
        let fc1 = Linear::new(&format!("{name}.fc1"), cfg.flat_dim(), cfg.feature_dim, init)?;
        let fc2 = Linear::new(&format!("{name}.fc2"), cfg.feature_dim, 1, init)?;
        Ok(Discriminator { name: name.into(), enc, fc1, fc2, place: None })
    }

    /// Whether this discriminator has a place head.
    pub fn has_place_head(&self) -> bool {
        self.place.is_some()
    }

    /// The place head on the forward's [`DiscOut::place_in`] → `[N, P]`, before any
    /// normalisation; an error naming the fix when the model has no head.
    pub fn place_head(&self, tape: &mut Tape, out: &DiscOut) -> Result<Var> {
        match (&self.place, out.place_in) {
            (Some(p), Some(x)) => p.head.forward(tape, x),
            _ => Err(Error::Invalid(format!(
                "{} has no place head: the model was trained without one (train with --place-weight > 0)",
                self.name
            ))),
        }
    }

    /// x: `[N, C, H, W]`.
    pub fn forward(&mut self, tape: &mut Tape, x: Var, mode: Mode) -> Result<DiscOut> {
        let e = self.enc.forward(tape, x, mode)?;
        let flat = tape.flatten(e[3])?;
        let features = self.fc1.forward(tape, flat)?;
        let h = tape.leaky_relu(features, 0.2)?;
        let logit = self.fc2.forward(tape, h)?;
        let place_in = match &self.place {
            Some(p) if p.pool => Some(spatial_mean(tape, e[p.layer - 1])?),
            Some(p) if p.layer == 4 => Some(flat),
            Some(p) => Some(tape.flatten(e[p.layer - 1])?),
            None => None,
        };
        Ok(DiscOut { features, logit, place_in })
    }

    /// The encoder's four outputs for x: `[N, C, H, W]`: enc1 `[N, w, H/2, W/2]`, enc2
    /// `[N, 2w, H/4, W/4]`, enc3 `[N, 4w, H/8, W/8]`, enc4 `[N, 8w, H/16, W/16]` (after
    /// their activations); the convolutional descriptors of `place::descriptor` read them.
    pub fn encode(&mut self, tape: &mut Tape, x: Var, mode: Mode) -> Result<[Var; 4]> {
        self.enc.forward(tape, x, mode)
    }

    pub fn params(&self) -> Vec<Param> {
        let mut v = self.enc.params();
        v.extend(self.fc1.params());
        v.extend(self.fc2.params());
        v.extend(self.place.iter().flat_map(|p| p.head.params()));
        v
    }

    fn bns_mut(&mut self) -> Vec<&mut BatchNorm> {
        self.enc.bns.iter_mut().collect()
    }

    fn bns(&self) -> Vec<&BatchNorm> {
        self.enc.bns.iter().collect()
    }
}

/// A divergence check of a model's state in flight ([`Gan::state_check`]).
pub struct StateCheck {
    /// A non-finite CPU tensor already found: (name, value).
    found: Option<(String, f32)>,
    /// The GPU tensors' names and their flags, in order.
    names: Vec<String>,
    flags: Vec<Tensor>,
}

impl StateCheck {
    /// The one-value flags to read back (0 when the tensor is finite, NaN otherwise).
    pub fn flags(&self) -> Vec<&Tensor> {
        self.flags.iter().collect()
    }
}

/// The four networks.
pub struct Gan {
    pub config: ModelConfig,
    pub backend: Backend,
    pub g_ab: Generator,
    pub g_ba: Generator,
    pub d_a: Discriminator,
    pub d_b: Discriminator,
}

impl Gan {
    /// DCGAN-initialised from `seed` (the same weights on both backends).
    pub fn new(config: ModelConfig, seed: u64, backend: Backend) -> Result<Self> {
        config.validate()?;
        let mut init = Init::new(seed, backend);
        let mut gan = Gan {
            config,
            backend,
            g_ab: Generator::new("g_ab", &config, &mut init)?,
            g_ba: Generator::new("g_ba", &config, &mut init)?,
            d_a: Discriminator::new("d_a", &config, &mut init)?,
            d_b: Discriminator::new("d_b", &config, &mut init)?,
        };
        // drawn last, so a model with a head has the same other weights as one without
        if config.place_dim > 0 {
            let head = Linear::new("d_a.place", config.place_in_dim(), config.place_dim, &mut init)?;
            gan.d_a.place = Some(PlaceHead { head, layer: config.place_layer, pool: config.place_pool });
        }
        Ok(gan)
    }

    /// Generator parameters (both directions).
    pub fn generator_params(&self) -> Vec<Param> {
        self.g_ab.params().into_iter().chain(self.g_ba.params()).collect()
    }

    /// Discriminator parameters (both domains).
    pub fn discriminator_params(&self) -> Vec<Param> {
        self.d_a.params().into_iter().chain(self.d_b.params()).collect()
    }

    fn bns_mut(&mut self) -> Vec<&mut BatchNorm> {
        let mut v = self.g_ab.bns_mut();
        v.extend(self.g_ba.bns_mut());
        v.extend(self.d_a.bns_mut());
        v.extend(self.d_b.bns_mut());
        v
    }

    fn bns(&self) -> Vec<&BatchNorm> {
        let mut v = self.g_ab.bns();
        v.extend(self.g_ba.bns());
        v.extend(self.d_a.bns());
        v.extend(self.d_b.bns());
        v
    }

    /// Calls `f` with every tensor of the model's state under its checkpoint name: the
    /// parameters, their optimizer state (`adam.<name>.m` / `.v`, once a step has made it)
    /// and the batch-norm running statistics.
    pub fn for_each_state(&self, mut f: impl FnMut(&str, &Tensor) -> Result<()>) -> Result<()> {
        for p in self.generator_params().iter().chain(&self.discriminator_params()) {
            let d = p.borrow();
            f(&d.name, &d.value)?;
            for (k, t) in &d.state {
                f(&format!("{}{}.{k}", store::OPTIMIZER_PREFIX, d.name), t)?;
            }
        }
        for bn in self.bns() {
            for (name, t) in bn.buffers() {
                f(&name, t)?;
            }
        }
        Ok(())
    }

    /// Starts the divergence check of the model's state ([`Gan::for_each_state`]): CPU tensors
    /// are scanned now; each GPU tensor is reduced on the device to one flag
    /// ([`store::finite_flag`]), to be read back with whatever else the caller reads
    /// ([`StateCheck::flags`]) and handed to [`Gan::non_finite_state`].
    pub fn state_check(&self) -> Result<StateCheck> {
        let mut check = StateCheck { found: None, names: Vec::new(), flags: Vec::new() };
        self.for_each_state(|name, t| {
            if let Some(v) = t.cpu_data() {
                if check.found.is_none() {
                    check.found = store::first_non_finite(v).map(|(_, x)| (name.to_string(), x));
                }
            } else if t.numel() > 0 {
                check.names.push(name.to_string());
                check.flags.push(store::finite_flag(t)?);
            }
            Ok(())
        })?;
        Ok(check)
    }

    /// The first tensor of the state that holds a non-finite value, with that value, given the
    /// values of `check`'s flags as read back (in [`StateCheck::flags`] order). A flagged GPU
    /// tensor is downloaded to find its value (the rare path).
    pub fn non_finite_state(&self, check: StateCheck, flags: &[f32]) -> Result<Option<(String, f32)>> {
        if check.found.is_some() {
            return Ok(check.found);
        }
        let Some(i) = flags.iter().position(|f| !f.is_finite()) else { return Ok(None) };
        let name = &check.names[i];
        let mut value = flags[i];
        self.for_each_state(|n, t| {
            if n == name {
                if let Some((_, x)) = store::first_non_finite(&t.to_vec()?) {
                    value = x;
                }
            }
            Ok(())
        })?;
        Ok(Some((name.clone(), value)))
    }

    /// The first tensor of the state that holds a non-finite value, with that value (one
    /// readback of one value per GPU tensor).
    pub fn first_non_finite(&self) -> Result<Option<(String, f32)>> {
        let check = self.state_check()?;
        let flags = Tensor::to_vec_many(&check.flags())?.into_iter().map(|v| v[0]).collect::<Vec<_>>();
        self.non_finite_state(check, &flags)
    }

    /// The config as checkpoint JSON, with `extra` keys (seed, training settings) merged in.
    pub fn config_json(&self, extra: &serde_json::Value) -> serde_json::Value {
        let mut v = serde_json::to_value(self.config).expect("config serialises");
        if let (Some(m), Some(e)) = (v.as_object_mut(), extra.as_object()) {
            for (k, x) in e {
                m.entry(k.clone()).or_insert(x.clone());
            }
        }
        v
    }

    /// Writes every parameter, running statistic and (when given) the optimizers' state.
    pub fn save(
        &mut self,
        path: &Path,
        step: u64,
        optimizers: Option<(&Optimizer, &Optimizer)>,
        extra: &serde_json::Value,
    ) -> Result<()> {
        let config = self.config_json(extra);
        let params: Vec<Param> = self.generator_params().into_iter().chain(self.discriminator_params()).collect();
        let bns = self.bns_mut();
        let buffers: Vec<(String, &Tensor)> = bns.iter().flat_map(|b| b.buffers()).collect();
        if let Some((g, d)) = optimizers {
            if g.steps != d.steps {
                return Err(Error::Invalid(format!("optimizers out of step: {} vs {}", g.steps, d.steps)));
            }
        }
        store::save(path, &params, &buffers, optimizers.map(|o| o.0), &config, step)
    }

    /// Reads the config of a checkpoint and builds the model from it on `backend`.
    pub fn load(path: &Path, backend: Backend) -> Result<(Gan, Checkpoint)> {
        let ckpt = checkpoint::load(path)?;
        let gan = Gan::from_checkpoint(&ckpt, backend)?;
        Ok((gan, ckpt))
    }

    /// The model a loaded checkpoint describes, with its weights and running statistics.
    pub fn from_checkpoint(ckpt: &Checkpoint, backend: Backend) -> Result<Gan> {
        let config: ModelConfig = serde_json::from_value(ckpt.config.clone()).map_err(|e| Error::File {
            path: ckpt.path.display().to_string(),
            msg: format!("metadata `config` does not describe a loopgan model: {e}"),
        })?;
        let mut gan = Gan::new(config, 0, backend)?;
        gan.restore(ckpt, None)?;
        Ok(gan)
    }

    /// Writes a copy of a model checkpoint that has no checksum (another tool's) with one
    /// ([`checkpoint::seal`]), after checking on the CPU that it is a whole loopgan model (its
    /// config, every weight and running statistic at its shape); `loopgan seal`.
    pub fn seal(input: &Path, out: &Path) -> Result<(Gan, Checkpoint)> {
        let ckpt = checkpoint::seal(input, out, |ck| Gan::from_checkpoint(ck, Backend::Cpu).map(drop))?;
        Ok((Gan::from_checkpoint(&ckpt, Backend::Cpu)?, ckpt))
    }

    /// Loads weights and running statistics for `--init`: as [`Gan::restore`] without
    /// optimizers, except that a place head the checkpoint lacks keeps its fresh weights (a
    /// place head trained on top of a model trained without one).
    pub fn restore_init(&mut self, ckpt: &Checkpoint) -> Result<()> {
        let fresh = self.d_a.place.take_if(|p| !ckpt.has(&p.head.weight.name()));
        let restored = self.restore(ckpt, None);
        self.d_a.place = self.d_a.place.take().or(fresh);
        restored
    }

    /// Loads weights and running statistics (and, when given, the optimizers' state).
    pub fn restore(&mut self, ckpt: &Checkpoint, optimizers: Option<(&mut Optimizer, &mut Optimizer)>) -> Result<()> {
        let backend = self.backend;
        let (g, d) = (self.generator_params(), self.discriminator_params());
        let (og, od) = optimizers.map_or((None, None), |(g, d)| (Some(g), Some(d)));
        store::restore(ckpt, &g, og, backend)?;
        store::restore(ckpt, &d, od, backend)?;
        for bn in self.bns_mut() {
            let c = [bn.running_mean.numel()];
            let mean = store::restore_buffer(ckpt, &format!("{}.bn.running_mean", bn.prefix), &c, backend)?;
            let var = store::restore_buffer(ckpt, &format!("{}.bn.running_var", bn.prefix), &c, backend)?;
            bn.set_buffers(mean, var);
        }
        Ok(())
    }
}
