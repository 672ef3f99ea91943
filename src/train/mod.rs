//! The coupled-GAN training step (DiscoGAN-style: adversarial and cycle terms, both directions) and the loop around it.
//!
//! One forward per step: a → g_ab → g_ba and b → g_ba → g_ab, each discriminator
//! once on its real batch and once on the fake one (never concatenated, batch
//! norm in training mode). The nets that do not depend on each other run at once
//! ([`Tape::fork`]: g_ab(a) with g_ba(b), then g_ba(g_ab(a)) with g_ab(g_ba(b)), each
//! discriminator pair), so each generator's batch norm sees its real batch first. The
//! G loss backpropagates only into the generators and the D loss only into the
//! discriminators — for the D loss that is the same as detaching the fakes — and both
//! are then updated together, from gradients taken at the same parameters.

pub mod augment;
pub mod csv_log;
pub mod exposure;
pub mod place;
pub mod plot;
pub mod pool;
pub mod recipe;
pub mod run;
pub mod sampler;
pub mod session;
pub mod settings;
pub mod validate;

use crate::data::Domain;
use crate::error::{Error, Result};
use crate::nn::model::Gan;
use crate::nn::optim::{Optimizer, OptimizerKind};
use crate::shape::Mode;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sampler::Sampler;

/// The adversarial loss: DiscoGAN's binary cross-entropy on logits, or least squares
/// (LSGAN, Mao et al. 2017: `mean((D − target)²)`), which does not saturate when the
/// discriminator wins.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GanLoss {
    Bce,
    Lsgan,
}

impl GanLoss {
    /// `bce` or `lsgan`.
    pub fn name(self) -> &'static str {
        match self {
            GanLoss::Bce => "bce",
            GanLoss::Lsgan => "lsgan",
        }
    }
}

/// How a reconstruction is compared with its original (the cycle and identity terms).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Recon {
    /// Mean squared error (the paper's).
    Mse,
    /// Mean absolute error (CycleGAN's).
    L1,
}

impl Recon {
    /// `mse` or `l1`.
    pub fn name(self) -> &'static str {
        match self {
            Recon::Mse => "mse",
            Recon::L1 => "l1",
        }
    }
}

/// Hyper-parameters of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainOptions {
    pub batch: usize,
    /// The generators' optimizer (and, with [`TrainOptions::d_lr`], the discriminators').
    pub optimizer: OptimizerKind,
    /// The discriminators' learning rate (the same rule as the generators').
    pub d_lr: f32,
    pub gan_loss: GanLoss,
    /// λ, the weight of the cycle terms.
    pub cycle_weight: f32,
    /// The distance of the cycle and identity terms.
    pub recon: Recon,
    /// Weight of the identity terms `|g_ab(b) − b| + |g_ba(a) − a|` (0: off).
    pub identity_weight: f32,
    /// Past fakes kept for the discriminators ([`pool::ImagePool`]; 0: off).
    pub pool: usize,
    /// Differentiable augmentation of every discriminator input, real and fake, in both
    /// losses (DiffAugment; [`augment::Policy::NONE`]: off).
    pub augment: augment::Policy,
    /// Weight of the structure terms `d(pn(g_ab(a)), pn(a)) + d(pn(g_ba(b)), pn(b))`, pn =
    /// SeqSLAM's patch normalisation (8×8, [`STRUCTURE_EPS`]), d the cycle distance (0: off).
    pub structure_weight: f32,
    /// The fraction of real training frames, both domains, darkened before anything sees
    /// them ([`exposure`]; 0: off).
    pub darken: f32,
    /// The place objective on `d_a`'s place head ([`place::PlaceOptions`]; weight 0: off).
    pub place: place::PlaceOptions,
    /// Seeds the batch order (the weights are seeded when the model is built).
    pub seed: u64,
}

impl Default for TrainOptions {
    /// The paper's recipe (see [`recipe::Recipe::paper`]).
    fn default() -> Self {
        TrainOptions {
            batch: 64,
            optimizer: OptimizerKind::adam(2e-4),
            d_lr: 2e-4,
            gan_loss: GanLoss::Bce,
            cycle_weight: 1.0,
            recon: Recon::Mse,
            identity_weight: 0.0,
            pool: 0,
            augment: augment::Policy::NONE,
            structure_weight: 0.0,
            darken: 0.0,
            place: place::PlaceOptions::OFF,
            seed: 1,
        }
    }
}

impl TrainOptions {
    /// What to lower when the run diverges, with the rates it ran at: both flags (a resumed
    /// run keeps its recorded --d-lr unless given one, and either network can drive the other
    /// into overflow through the adversarial terms).
    fn lower(&self) -> String {
        let (lr, d_lr) = (self.optimizer.lr(), self.d_lr);
        if lr == d_lr {
            format!("--lr and --d-lr (both now {lr:e})")
        } else {
            format!("--lr (now {lr:e}, the generators') or --d-lr (now {d_lr:e}, the discriminators')")
        }
    }

    /// Refuses settings that would train nonsense rather than let them mean "off" or
    /// diverge: learning rates must be positive and finite, loss weights finite and ≥ 0.
    pub fn check(&self) -> Result<()> {
        let (lr, wd) = (self.optimizer.lr(), self.optimizer.weight_decay());
        for (flag, v, positive) in [
            ("--lr", lr, true),
            ("--d-lr", self.d_lr, true),
            ("--weight-decay", wd, false),
            ("--cycle-weight", self.cycle_weight, false),
            ("--identity-weight", self.identity_weight, false),
            ("--structure-weight", self.structure_weight, false),
            ("--place-weight", self.place.weight, false),
        ] {
            let ok = v.is_finite() && if positive { v > 0.0 } else { v >= 0.0 };
            if !ok {
                let want = if positive { "a positive number" } else { "a number ≥ 0 (0 turns it off)" };
                return Err(Error::Invalid(format!("{flag} {v} is not usable; give {want}")));
            }
        }
        if !(0.0..=1.0).contains(&self.darken) {
            return Err(Error::Invalid(format!(
                "--darken {} is not a fraction of frames; give a number from 0 (off) to 1",
                self.darken
            )));
        }
        self.place.check()
    }
}

/// The loss terms of one step, as written to `losses.csv`. L is the adversarial loss
/// ([`GanLoss`]: BCE on the logits or least squares), d the cycle distance ([`Recon`]:
/// MSE or L1); with augmentation the discriminators see augmented images.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Losses {
    /// L(d_b(g_ab(a)), real).
    pub g_adv_ab: f32,
    /// L(d_a(g_ba(b)), real).
    pub g_adv_ba: f32,
    /// d(g_ba(g_ab(a)), a).
    pub cycle_a: f32,
    /// d(g_ab(g_ba(b)), b).
    pub cycle_b: f32,
    /// The generators' loss: both adversarial terms and the weighted cycle, identity and
    /// structure terms.
    pub g_total: f32,
    /// L(d_a(a), real) + L(d_a(g_ba(b)), fake).
    pub d_a: f32,
    /// L(d_b(b), real) + L(d_b(g_ab(a)), fake).
    pub d_b: f32,
    /// d_a + d_b.
    pub d_total: f32,
    /// The identity terms, unweighted (0 when off).
    pub identity: f32,
    /// The structure terms, unweighted (0 when off).
    pub structure: f32,
    /// The place term, unweighted (0 when off).
    pub place: f32,
}

/// Patch side of the structure terms: SeqSLAM's.
pub const STRUCTURE_PATCH: usize = 8;
/// ε of the structure terms' patch normalisation, on the model's [−1, 1] scale: a cell
/// whose standard deviation is below ~0.03 (4 grey levels) is damped rather than blown up,
/// so flat sky and snow do not dominate the gradient.
pub const STRUCTURE_EPS: f32 = 1e-3;

/// Column names of `losses.csv` after `step`; the cycle terms' names contain `cycle`.
pub const LOSS_COLUMNS: [&str; 11] = [
    "g_adv_ab",
    "g_adv_ba",
    "cycle_a",
    "cycle_b",
    "g_total",
    "d_a",
    "d_b",
    "d_total",
    "identity",
    "structure",
    "place",
];

/// Column counts of `losses.csv` files written before the later terms existed (they read as 0).
pub const OLDER_LOSS_COLUMNS: [usize; 2] = [8, 10];

impl Losses {
    pub fn values(&self) -> [f32; 11] {
        [
            self.g_adv_ab,
            self.g_adv_ba,
            self.cycle_a,
            self.cycle_b,
            self.g_total,
            self.d_a,
            self.d_b,
            self.d_total,
            self.identity,
            self.structure,
            self.place,
        ]
    }

    fn from_values(v: &[f32]) -> Self {
        Losses {
            g_adv_ab: v[0],
            g_adv_ba: v[1],
            cycle_a: v[2],
            cycle_b: v[3],
            g_total: v[4],
            d_a: v[5],
            d_b: v[6],
            d_total: v[7],
            identity: v[8],
            structure: v[9],
            place: v[10],
        }
    }

    /// The first non-finite term, if any.
    pub fn non_finite(&self) -> Option<(&'static str, f32)> {
        LOSS_COLUMNS.iter().zip(self.values()).find(|(_, v)| !v.is_finite()).map(|(n, v)| (*n, v))
    }
}

/// The model, its two optimizers and the data, stepping.
pub struct Trainer {
    pub gan: Gan,
    pub opt_g: Optimizer,
    pub opt_d: Optimizer,
    /// Steps taken.
    pub step: u64,
    pub options: TrainOptions,
    a: Domain,
    b: Domain,
    sampler_a: Sampler,
    sampler_b: Sampler,
    pool_a: pool::ImagePool,
    pool_b: pool::ImagePool,
}

impl Trainer {
    /// Checks the options ([`TrainOptions::check`]), that the data fit the model and that
    /// the batch fits the data.
    pub fn new(gan: Gan, a: Domain, b: Domain, options: TrainOptions) -> Result<Self> {
        options.check()?;
        let want = gan.config.image_shape();
        for (name, d) in [("A", &a), ("B", &b)] {
            if d.shape != want {
                return Err(Error::Invalid(format!(
                    "domain {name} frames are {:?} but the model takes {want:?} (channels, height, width)",
                    d.shape
                )));
            }
            if options.batch == 0 || options.batch > d.n {
                return Err(Error::Invalid(format!(
                    "batch {} does not fit domain {name}'s {} images; use --batch between 1 and {}",
                    options.batch, d.n, d.n
                )));
            }
        }
        if options.place.on() && !gan.d_a.has_place_head() {
            return Err(Error::Invalid(
                "the place term needs d_a's place head: build the model with a place dim > 0".into(),
            ));
        }
        let opt_g = Optimizer::new(options.optimizer, gan.generator_params());
        let opt_d = Optimizer::new(options.optimizer.with_lr(options.d_lr), gan.discriminator_params());
        let (sampler_a, sampler_b) = (Sampler::new(a.n, options.seed), Sampler::new(b.n, options.seed ^ 0xB));
        let (pool_a, pool_b) = (
            pool::ImagePool::new(options.pool, options.seed ^ 0xA1),
            pool::ImagePool::new(options.pool, options.seed ^ 0xB1),
        );
        Ok(Trainer { gan, opt_g, opt_d, step: 0, options, a, b, sampler_a, sampler_b, pool_a, pool_b })
    }

    /// Writes the model, both optimizers' state and the step count to `path` atomically.
    pub fn save(&mut self, path: &std::path::Path, extra: &serde_json::Value) -> Result<()> {
        self.gan.save(path, self.step, Some((&self.opt_g, &self.opt_d)), extra)
    }

    /// Continues from a checkpoint written by [`Trainer::save`]: weights, running
    /// statistics, optimizer state and step count.
    pub fn resume(&mut self, ckpt: &crate::nn::checkpoint::Checkpoint) -> Result<()> {
        self.gan.restore(ckpt, Some((&mut self.opt_g, &mut self.opt_d)))?;
        self.step = ckpt.step;
        Ok(())
    }

    /// One training step; returns its losses. A non-finite loss, or a non-finite value
    /// anywhere in the updated state (weights, batch-norm running statistics, optimizer
    /// state; [`Gan::state_check`]), is [`Error::Diverged`] naming it: the caller must not
    /// save the (already updated) state.
    pub fn train_step(&mut self) -> Result<Losses> {
        if self.options.place.only {
            return self.place_step();
        }
        let backend = self.gan.backend;
        let o = self.options;
        let ia = self.sampler_a.batch(self.step, o.batch);
        let ib = self.sampler_b.batch(self.step, o.batch);
        let (xa, xb) = {
            let _p = crate::profile::scope("batch_upload", backend);
            let mut rng = exposure::rng(o.seed, self.step);
            (
                exposure::batch(&self.a, &ia, o.darken, &mut rng, backend)?,
                exposure::batch(&self.b, &ib, o.darken, &mut rng, backend)?,
            )
        };
        let Gan { g_ab, g_ba, d_a, d_b, .. } = &mut self.gan;
        let mut t = Tape::new(backend);
        let (a, b) = (t.input(xa), t.input(xb));
        let tr = Mode::Train;
        let (fake_b, fake_a) = t.fork(|t| g_ab.forward(t, a, tr), |t| g_ba.forward(t, b, tr))?;
        let (rec_a, rec_b) = t.fork(|t| g_ba.forward(t, fake_b, tr), |t| g_ab.forward(t, fake_a, tr))?;
        // every discriminator input is augmented afresh, real and fake alike
        let mut rng = augment_rng(o.seed, self.step);
        let mut aug = |t: &mut Tape, x: Var| augment::apply(t, x, &o.augment, &mut rng);
        let (xb, xa) = (aug(&mut t, fake_b)?, aug(&mut t, fake_a)?);
        let (d_fake_b, d_fake_a) =
            t.fork(|t| Ok(d_b.forward(t, xb, tr)?.logit), |t| Ok(d_a.forward(t, xa, tr)?.logit))?;
        let (xa, xb) = (aug(&mut t, a)?, aug(&mut t, b)?);
        let mut real_a = None;
        let (d_real_a, d_real_b) = t.fork(
            |t| {
                let o = d_a.forward(t, xa, tr)?;
                real_a = Some(o);
                Ok(o.logit)
            },
            |t| Ok(d_b.forward(t, xb, tr)?.logit),
        )?;
        let place = match real_a.filter(|_| o.place.on()) {
            Some(out) => Some(place_forward(&mut t, d_a, &out, rec_a, (&self.a, &ia), (o, self.step), &mut aug)?),
            None => None,
        };

        let g_adv_ab = adversarial(&mut t, o.gan_loss, d_fake_b, 1.0)?;
        let g_adv_ba = adversarial(&mut t, o.gan_loss, d_fake_a, 1.0)?;
        let cycle_a = recon(&mut t, o.recon, rec_a, a)?;
        let cycle_b = recon(&mut t, o.recon, rec_b, b)?;
        let adv = t.add(g_adv_ab, g_adv_ba)?;
        let cycle = t.add(cycle_a, cycle_b)?;
        let cycle = t.scale(cycle, o.cycle_weight)?;
        let mut g_total = t.add(adv, cycle)?;
        let mut identity = None;
        if o.identity_weight > 0.0 {
            let (same_a, same_b) = t.fork(|t| g_ba.forward(t, a, tr), |t| g_ab.forward(t, b, tr))?;
            let ia = recon(&mut t, o.recon, same_a, a)?;
            let ib = recon(&mut t, o.recon, same_b, b)?;
            let idt = t.add(ia, ib)?;
            let weighted = t.scale(idt, o.identity_weight)?;
            g_total = t.add(g_total, weighted)?;
            identity = Some(idt);
        }
        let mut structure = None;
        if o.structure_weight > 0.0 {
            let pn = |t: &mut Tape, x: Var| t.patch_norm(x, STRUCTURE_PATCH, STRUCTURE_EPS);
            let (pa, pfb) = (pn(&mut t, a)?, pn(&mut t, fake_b)?);
            let (pb, pfa) = (pn(&mut t, b)?, pn(&mut t, fake_a)?);
            let sa = recon(&mut t, o.recon, pfb, pa)?;
            let sb = recon(&mut t, o.recon, pfa, pb)?;
            let st = t.add(sa, sb)?;
            let weighted = t.scale(st, o.structure_weight)?;
            g_total = t.add(g_total, weighted)?;
            structure = Some(st);
        }

        // with a pool, the discriminators judge a mix of this step's fakes and earlier ones
        let (d_fake_a, d_fake_b) = if o.pool > 0 {
            let pa = self.pool_a.query(&t.value(fake_a), self.step)?;
            let pb = self.pool_b.query(&t.value(fake_b), self.step)?;
            let (pa, pb) = (t.input(pa), t.input(pb));
            let (pa, pb) = (aug(&mut t, pa)?, aug(&mut t, pb)?);
            t.fork(|t| Ok(d_a.forward(t, pa, tr)?.logit), |t| Ok(d_b.forward(t, pb, tr)?.logit))?
        } else {
            (d_fake_a, d_fake_b)
        };
        let ra = adversarial(&mut t, o.gan_loss, d_real_a, 1.0)?;
        let fa = adversarial(&mut t, o.gan_loss, d_fake_a, 0.0)?;
        let d_a = t.add(ra, fa)?;
        let rb = adversarial(&mut t, o.gan_loss, d_real_b, 1.0)?;
        let fb = adversarial(&mut t, o.gan_loss, d_fake_b, 0.0)?;
        let d_b = t.add(rb, fb)?;
        let mut d_total = t.add(d_a, d_b)?;
        if let Some(p) = place {
            let weighted = t.scale(p, o.place.weight)?;
            d_total = t.add(d_total, weighted)?;
        }

        {
            let _p = crate::profile::scope("zero_grad", backend);
            self.opt_g.zero_grad();
            self.opt_d.zero_grad();
        }
        let (gp, dp) = (self.opt_g.params().to_vec(), self.opt_d.params().to_vec());
        t.backward_for(g_total, |p| gp.iter().any(|q| q.same(p)))?;
        t.backward_for(d_total, |p| dp.iter().any(|q| q.same(p)))?;
        self.opt_g.step()?;
        self.opt_d.step()?;

        self.finish(
            &t,
            [g_adv_ab, g_adv_ba, cycle_a, cycle_b, g_total, d_a, d_b, d_total],
            [identity, structure, place],
        )
    }

    /// A step of the place objective alone ([`place::PlaceOptions::only`]): the place term on
    /// `d_a` and its head, the generators frozen (their reconstructions, for the bridge, on
    /// running statistics) and `d_b` untouched. The GAN columns of its losses are 0.
    fn place_step(&mut self) -> Result<Losses> {
        let backend = self.gan.backend;
        let o = self.options;
        let ia = self.sampler_a.batch(self.step, o.batch);
        let xa = exposure::batch(&self.a, &ia, o.darken, &mut exposure::rng(o.seed, self.step), backend)?;
        let Gan { g_ab, g_ba, d_a, .. } = &mut self.gan;
        let mut t = Tape::new(backend);
        let a = t.input(xa);
        let rec_a = if o.place.translation {
            let fake_b = g_ab.forward(&mut t, a, Mode::Eval)?;
            g_ba.forward(&mut t, fake_b, Mode::Eval)?
        } else {
            a
        };
        let mut rng = augment_rng(o.seed, self.step);
        let mut aug = |t: &mut Tape, x: Var| augment::apply(t, x, &o.augment, &mut rng);
        let xa = aug(&mut t, a)?;
        let out = d_a.forward(&mut t, xa, Mode::Train)?;
        let place = place_forward(&mut t, d_a, &out, rec_a, (&self.a, &ia), (o, self.step), &mut aug)?;
        let d_total = t.scale(place, o.place.weight)?;
        self.opt_d.zero_grad();
        let dp = self.opt_d.params().to_vec();
        t.backward_for(d_total, |p| dp.iter().any(|q| q.same(p)))?;
        self.opt_d.step()?;
        // the generators are frozen; their optimizer's count follows so a checkpoint stays whole
        self.opt_g.steps = self.opt_d.steps;
        // the GAN columns hold 0, so a non-finite place term is named as itself
        let zero = t.input(Tensor::new(&[1], vec![0.0], backend)?);
        self.finish(&t, [zero, zero, zero, zero, zero, zero, zero, d_total], [None, None, Some(place)])
    }

    /// Reads a step's losses back with the updated state's divergence check and counts the step.
    fn finish(&mut self, t: &Tape, vars: [Var; 8], optional: [Option<Var>; 3]) -> Result<Losses> {
        let backend = self.gan.backend;
        let o = self.options;
        // the updated state's divergence check: CPU tensors scanned here, one flag per GPU
        // tensor read back with the losses
        let check = {
            let _p = crate::profile::scope("finite_check", backend);
            self.gan.state_check()?
        };
        let values: Vec<_> = vars.iter().chain(optional.iter().flatten()).map(|&v| t.value(v)).collect();
        let mut refs: Vec<&Tensor> = values.iter().map(|v| &**v).collect();
        let n_losses = refs.len();
        refs.extend(check.flags());
        let _p = crate::profile::scope("loss_readback", backend);
        let mut got = Tensor::to_vec_many(&refs)?.into_iter().map(|v| v[0]);
        let mut scalars: Vec<f32> = got.by_ref().take(vars.len()).collect();
        scalars.extend(optional.iter().map(|v| if v.is_some() { got.next().unwrap_or(0.0) } else { 0.0 }));
        let flags: Vec<f32> = got.collect();
        debug_assert_eq!(flags.len() + n_losses, refs.len());
        let losses = Losses::from_values(&scalars);
        self.step += 1;
        let diverged =
            |what: String, value: f32| Error::Diverged { step: self.step, what, value, lower: o.lower(), kept: None };
        if let Some((name, v)) = losses.non_finite() {
            return Err(diverged(format!("loss `{name}`"), v));
        }
        if let Some((name, v)) = self.gan.non_finite_state(check, &flags)? {
            return Err(diverged(format!("a value of tensor `{name}`"), v));
        }
        Ok(losses)
    }
}

/// The rng of step `step`'s augmentation draws: a pure function of (seed, step), so a resumed
/// run draws what it would have.
fn augment_rng(seed: u64, step: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ step.wrapping_mul(0xA076_1D64_78BD_642F) ^ 0xA6)
}

/// The place term's forward ([`place::PlaceOptions::term`]): the head on the batch's `d_a`
/// forward `real`, on its route neighbours (augmented afresh) and, with the bridge, on the
/// batch's cycle reconstructions `rec_a` (augmented).
fn place_forward(
    t: &mut Tape,
    d_a: &mut crate::nn::model::Discriminator,
    real: &crate::nn::model::DiscOut,
    rec_a: Var,
    (domain, batch): (&Domain, &[usize]),
    (o, step): (TrainOptions, u64),
    aug: &mut impl FnMut(&mut Tape, Var) -> Result<Var>,
) -> Result<Var> {
    let tr = Mode::Train;
    let near = o.place.neighbours(batch, domain.n, o.seed, step);
    let xn = t.input(domain.batch(&near, t.backend())?);
    let xn = aug(t, xn)?;
    let near_out = d_a.forward(t, xn, tr)?;
    let hr = if o.place.translation {
        let xr = aug(t, rec_a)?;
        let rec_out = d_a.forward(t, xr, tr)?;
        Some(d_a.place_head(t, &rec_out)?)
    } else {
        None
    };
    let (ha, hn) = (d_a.place_head(t, real)?, d_a.place_head(t, &near_out)?);
    o.place.term(t, (ha, hn, hr), batch, &near)
}

/// The adversarial term of `logits` against the constant `target` (1 real, 0 fake).
fn adversarial(t: &mut Tape, kind: GanLoss, logits: Var, target: f32) -> Result<Var> {
    match kind {
        GanLoss::Bce => t.bce_with_logits(logits, target),
        GanLoss::Lsgan => {
            let c = {
                let v = t.value(logits);
                Tensor::new(v.shape(), vec![target; v.numel()], v.backend())?
            };
            let c = t.input(c);
            t.mse(logits, c)
        }
    }
}

/// The reconstruction distance between `x` and its original `target`.
fn recon(t: &mut Tape, kind: Recon, x: Var, target: Var) -> Result<Var> {
    match kind {
        Recon::Mse => t.mse(x, target),
        Recon::L1 => t.l1(x, target),
    }
}
