//! Training the coupled GANs on the synthetic route: the cycle loss falls on both
//! backends, the backends agree from the same initial weights, a stopped and
//! resumed run continues exactly, and a diverging run stops.

mod common;

use loopgan::data::synth::{generate, SynthConfig};
use loopgan::data::Domain;
use loopgan::nn::model::{Gan, ModelConfig};
use loopgan::nn::optim::OptimizerKind;
use loopgan::train::place::{PlaceLoss, PlaceOptions};
use loopgan::train::{TrainOptions, Trainer};
use loopgan::Backend;

const CFG: ModelConfig = ModelConfig {
    image_channels: 3,
    image_height: 32,
    image_width: 32,
    base_channels: 8,
    feature_dim: 16,
    place_dim: 0,
    place_layer: 4,
    place_pool: false,
};

/// [`CFG`] with a place head of 8 on enc3 (heads on enc4: the descriptor tests).
const PLACE_CFG: ModelConfig = ModelConfig { place_dim: 8, place_layer: 3, ..CFG };

fn domains(frames: usize) -> (Domain, Domain) {
    let (s, w) = generate(&SynthConfig { frames, width: 32, height: 32, channels: 3, seed: 5 }).unwrap();
    (Domain::from_pixels(&s, [3, 32, 32]).unwrap(), Domain::from_pixels(&w, [3, 32, 32]).unwrap())
}

fn trainer(backend: Backend, batch: usize) -> Trainer {
    let (a, b) = domains(48);
    // λ = 10 weighs the cycle terms up so a few dozen steps show them fall
    let opts = TrainOptions { batch, optimizer: OptimizerKind::adam(2e-3), cycle_weight: 10.0, ..Default::default() };
    Trainer::new(Gan::new(CFG, 3, backend).unwrap(), a, b, opts).unwrap()
}

fn cycle_falls(backend: Backend, steps: usize) {
    let mut t = trainer(backend, 8);
    let losses: Vec<_> = (0..steps).map(|_| t.train_step().unwrap()).collect();
    let cycle = |l: &loopgan::train::Losses| l.cycle_a + l.cycle_b;
    let start = cycle(&losses[0]);
    let end: f32 = losses[steps - 5..].iter().map(cycle).sum::<f32>() / 5.0;
    eprintln!("{backend}: cycle loss {start:.4} → {end:.4} over {steps} steps");
    assert!(end < 0.5 * start, "{backend}: cycle loss {start} → {end} did not fall well below its start");
    assert_eq!(t.step, steps as u64);
}

#[test]
fn cycle_loss_falls_on_cpu() {
    cycle_falls(Backend::Cpu, 40);
}

#[test]
fn cycle_loss_falls_on_gpu() {
    if common::gpu_available() {
        cycle_falls(Backend::Gpu, 20);
    }
}

/// From the same initial weights the backends compute the same first losses: the
/// first step's exactly up to f32 summation order (rtol 1e-4), the next two after
/// Adam updates within rtol 2e-3.
/// The CPU and GPU losses of one step agree within 1e-5 + rtol·|cpu|, term by term; a
/// failure names the worst term relative to its tolerance and lists every term.
fn assert_losses_agree(step: usize, lc: &loopgan::train::Losses, lg: &loopgan::train::Losses, rtol: f32) {
    let terms: Vec<(&str, f32, f32)> =
        loopgan::train::LOSS_COLUMNS.iter().zip(lc.values()).zip(lg.values()).map(|((n, a), b)| (*n, a, b)).collect();
    let ratio = |&(_, a, b): &(&str, f32, f32)| (a - b).abs() / (1e-5 + rtol * a.abs());
    let worst = terms.iter().max_by(|x, y| ratio(x).total_cmp(&ratio(y))).unwrap();
    assert!(ratio(worst) <= 1.0, "step {step}: worst {worst:?} (cpu, gpu) of {terms:?}");
}

#[test]
fn backends_agree_on_the_first_steps() {
    if !common::gpu_available() {
        return;
    }
    let (mut c, mut g) = (trainer(Backend::Cpu, 4), trainer(Backend::Gpu, 4));
    for step in 0..3 {
        let (lc, lg) = (c.train_step().unwrap(), g.train_step().unwrap());
        let rtol = if step == 0 { 1e-4 } else { 2e-3 };
        assert_losses_agree(step + 1, &lc, &lg, rtol);
    }
}

/// Every training option at once (LSGAN, L1 cycle and identity terms, a pool of past fakes,
/// DiffAugment on every discriminator input, the structure terms, darkened frames, a slower
/// discriminator, the place term with either loss, its head flattened or pooled):
/// the backends agree on the losses of the first steps, as for the paper's recipe.
#[test]
fn backends_agree_with_every_training_option() {
    use loopgan::train::{augment::Policy, GanLoss, Recon};
    if !common::gpu_available() {
        return;
    }
    let opts = TrainOptions {
        batch: 4,
        optimizer: OptimizerKind::adam(2e-3),
        d_lr: 5e-4,
        gan_loss: GanLoss::Lsgan,
        cycle_weight: 10.0,
        recon: Recon::L1,
        identity_weight: 0.5,
        pool: 6,
        augment: Policy::ALL,
        structure_weight: 1.0,
        darken: 0.5,
        place: PlaceOptions { weight: 1.0, translation: true, ..PlaceOptions::OFF },
        seed: 4,
    };
    for (loss, place_pool) in [(PlaceLoss::Supcon, false), (PlaceLoss::Ms, true)] {
        let opts = TrainOptions { place: PlaceOptions { loss, ..opts.place }, ..opts };
        let make = |backend| {
            let (a, b) = domains(48);
            Trainer::new(Gan::new(ModelConfig { place_pool, ..PLACE_CFG }, 3, backend).unwrap(), a, b, opts).unwrap()
        };
        let (mut c, mut g) = (make(Backend::Cpu), make(Backend::Gpu));
        for step in 0..3 {
            let (lc, lg) = (c.train_step().unwrap(), g.train_step().unwrap());
            assert!(lc.identity > 0.0 && lc.structure > 0.0 && lc.place > 0.0, "{loss:?}: {lc:?}");
            let rtol = if step == 0 { 1e-4 } else { 3e-3 };
            assert_losses_agree(step + 1, &lc, &lg, rtol);
        }
    }
}

/// A pooled place head reads its layer averaged over space: `[N, 4w]` from enc3, each value
/// the mean of its channel's plane (checked against the encoder's own output), and its
/// weight is `[P, 4w]`; the flattened head reads `[N, 4w·H/8·W/8]`.
#[test]
fn a_pooled_place_head_reads_the_spatial_mean_of_its_layer() {
    use loopgan::shape::Mode;
    use loopgan::tape::Tape;
    let (a, _) = domains(8);
    for pool in [true, false] {
        let cfg = ModelConfig { place_pool: pool, ..PLACE_CFG };
        let mut gan = Gan::new(cfg, 3, Backend::Cpu).unwrap();
        let w = cfg.base_channels * 4;
        let head = gan.d_a.params().into_iter().find(|p| p.name() == "d_a.place.weight").unwrap();
        assert_eq!(head.shape(), [8, if pool { w } else { w * 4 * 4 }], "pool {pool}");
        let mut tape = Tape::new(Backend::Cpu);
        let x = tape.input(a.batch(&[0, 3, 5], Backend::Cpu).unwrap());
        let out = gan.d_a.forward(&mut tape, x, Mode::Eval).unwrap();
        let enc3 = gan.d_a.encode(&mut tape, x, Mode::Eval).unwrap()[2];
        let (got, e) = (tape.value(out.place_in.unwrap()).to_vec().unwrap(), tape.value(enc3).to_vec().unwrap());
        if pool {
            assert_eq!(got.len(), 3 * w);
            for (k, v) in got.iter().enumerate() {
                let plane = &e[k * 16..(k + 1) * 16];
                let mean = plane.iter().map(|&v| v as f64).sum::<f64>() / 16.0;
                assert!((*v as f64 - mean).abs() <= 1e-6 + 1e-5 * mean.abs(), "channel {k}: {v} vs {mean}");
            }
            assert!(got.iter().any(|&v| v.abs() > 1e-3), "a trivially small mean");
        } else {
            assert_eq!(got, e, "the flattened head reads enc3 as it is");
        }
    }
}

#[test]
fn a_resumed_run_continues_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.safetensors");
    let mut straight = trainer(Backend::Cpu, 4);
    let want: Vec<_> = (0..6).map(|_| straight.train_step().unwrap()).collect();

    let mut first = trainer(Backend::Cpu, 4);
    for l in &want[..3] {
        assert_eq!(&first.train_step().unwrap(), l);
    }
    first.save(&path, &serde_json::json!({"seed": 3})).unwrap();
    drop(first);

    // a fresh trainer with other initial weights, then the checkpoint
    let (a, b) = domains(48);
    let opts =
        TrainOptions { batch: 4, optimizer: OptimizerKind::adam(2e-3), cycle_weight: 10.0, ..Default::default() };
    let mut resumed = Trainer::new(Gan::new(CFG, 99, Backend::Cpu).unwrap(), a, b, opts).unwrap();
    resumed.resume(&loopgan::nn::checkpoint::load(&path).unwrap()).unwrap();
    assert_eq!(resumed.step, 3);
    for l in &want[3..] {
        assert_eq!(&resumed.train_step().unwrap(), l, "resumed step {}", resumed.step);
    }
}

#[test]
fn a_diverging_run_stops_with_a_message() {
    let mut t = trainer(Backend::Cpu, 4);
    t.gan.g_ab.params()[0].borrow_mut().value =
        loopgan::Tensor::new(&[8, 3, 4, 4], vec![f32::NAN; 384], Backend::Cpu).unwrap();
    let e = t.train_step().unwrap_err();
    assert!(matches!(e, loopgan::Error::Diverged { step: 1, .. }), "{e}");
    assert!(e.to_string().contains("diverged") && e.to_string().contains("checkpoint"), "{e}");
}

#[test]
fn batch_and_shape_mismatches_are_clear_errors() {
    let (a, b) = domains(6);
    let e = Trainer::new(
        Gan::new(CFG, 3, Backend::Cpu).unwrap(),
        a.clone(),
        b.clone(),
        TrainOptions { batch: 7, ..Default::default() },
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("batch 7") && e.to_string().contains("6 images"), "{e}");
    let grey = ModelConfig { image_channels: 1, ..CFG };
    let e =
        Trainer::new(Gan::new(grey, 3, Backend::Cpu).unwrap(), a, b, TrainOptions { batch: 2, ..Default::default() })
            .err()
            .unwrap();
    assert!(e.to_string().contains("[3, 32, 32]") && e.to_string().contains("[1, 32, 32]"), "{e}");
}

#[test]
fn the_step_is_the_same_bits_on_one_thread_and_on_two() {
    use loopgan::train::{augment::Policy, GanLoss, Recon};
    // every option, so every fork of the step runs (on two threads, its nets at once)
    let opts = TrainOptions {
        batch: 4,
        optimizer: OptimizerKind::adam(2e-3),
        gan_loss: GanLoss::Lsgan,
        recon: Recon::L1,
        identity_weight: 0.5,
        pool: 6,
        augment: Policy::ALL,
        structure_weight: 1.0,
        place: PlaceOptions { weight: 1.0, translation: true, ..PlaceOptions::OFF },
        ..Default::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let (a, b) = domains(48);
            let mut t = Trainer::new(Gan::new(PLACE_CFG, 3, Backend::Cpu).unwrap(), a, b, opts).unwrap();
            let losses: Vec<_> = (0..3).map(|_| t.train_step().unwrap()).collect();
            let path = dir.path().join(format!("{threads}.safetensors"));
            t.save(&path, &serde_json::json!({})).unwrap();
            (losses, loopgan::nn::checkpoint::load(&path).unwrap().tensors)
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.0, two.0, "losses");
    assert_eq!(one.1.len(), two.1.len());
    let differ: Vec<_> = one.1.iter().filter(|(k, v)| two.1.get(*k) != Some(v)).map(|(k, _)| k.clone()).collect();
    assert!(differ.is_empty(), "tensors that differ between one thread and two: {differ:?}");
}

/// A non-finite value in the optimizer state is divergence in the step it appears, though the
/// losses are finite (Adam's update is 0 where v is inf): the error names the tensor, the step
/// and the learning rates to lower, with their values.
#[test]
fn non_finite_optimizer_state_is_divergence() {
    let backends = if common::gpu_available() { &[Backend::Cpu, Backend::Gpu][..] } else { &[Backend::Cpu] };
    for (&backend, net) in backends.iter().flat_map(|b| [(b, 0), (b, 1)]) {
        let mut t = trainer(backend, 4);
        t.train_step().unwrap();
        let p = if net == 0 { t.gan.g_ba.params()[2].clone() } else { t.gan.d_b.params()[1].clone() };
        let name = p.name();
        {
            let mut d = p.borrow_mut();
            let (k, v) = &mut d.state[1];
            assert_eq!(*k, "v");
            let mut vals = v.to_vec().unwrap();
            vals[0] = f32::INFINITY;
            *v = loopgan::Tensor::new(v.shape(), vals, backend).unwrap();
        }
        let e = t.train_step().unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, loopgan::Error::Diverged { step: 2, .. }), "{backend}: {msg}");
        assert!(msg.contains(&format!("`adam.{name}.v`")) && msg.contains("is inf"), "{msg}");
        assert!(msg.contains("--lr (now 2e-3") && msg.contains("--d-lr (now 2e-4"), "{msg}");
    }
}

/// The place term adds a contrastive loss to the discriminators' total and nothing else: at the
/// first step (same weights, same batches) d_a and d_b are unchanged, d_total grows by the
/// weighted term, which is positive and below log(batch) + a margin for a model that knows no
/// places yet, with and without the translation bridge; a model without a head, a negative
/// weight and a gap not above the window are refused.
#[test]
fn the_place_term_adds_to_the_discriminators_loss_only() {
    let make = |place: PlaceOptions, cfg: ModelConfig| {
        let (a, b) = domains(48);
        let opts = TrainOptions { batch: 8, place, ..Default::default() };
        Trainer::new(Gan::new(cfg, 3, Backend::Cpu).unwrap(), a, b, opts)
    };
    let off = make(PlaceOptions::OFF, CFG).unwrap().train_step().unwrap();
    // supcon is at most log B + a margin; ms at most ½ log(1 + B e³) + (1/50) log(1 + B e²⁵)
    for (loss, bound) in [(PlaceLoss::Supcon, (8f32).ln() + 0.5), (PlaceLoss::Ms, 3.2)] {
        for translation in [false, true] {
            // p 3, q 10: on a 48-frame route nearly every other column is a negative
            let place = PlaceOptions { weight: 2.0, window: 3, gap: 10, translation, loss, ..PlaceOptions::OFF };
            let on = make(place, PLACE_CFG).unwrap().train_step().unwrap();
            assert_eq!((off.d_a, off.d_b, off.g_total), (on.d_a, on.d_b, on.g_total), "{off:?} {on:?}");
            let term = (on.d_total - off.d_total) / 2.0;
            assert!((term - on.place).abs() <= 1e-5 * on.place, "d_total grows by {term}, the term is {}", on.place);
            assert!(term > 0.0 && term < bound, "{loss:?} place term {term}: {off:?} {on:?}");
        }
    }
    let refused = |place: PlaceOptions, cfg: ModelConfig| make(place, cfg).err().expect("refused").to_string();
    let on = PlaceOptions { weight: 1.0, ..PlaceOptions::OFF };
    assert!(refused(on, CFG).contains("place head"));
    assert!(refused(PlaceOptions { weight: -1.0, ..on }, PLACE_CFG).contains("--place-weight -1"));
    assert!(refused(PlaceOptions { gap: 1, ..on }, PLACE_CFG).contains("--place-gap 1"));
}

/// The place term alone (`--place-only`): d_a and its head learn, the generators and d_b keep
/// every weight bit for bit, the GAN columns are 0, and the term falls on the synthetic route.
#[test]
fn the_place_term_alone_trains_the_head_and_freezes_the_rest() {
    let (a, b) = domains(48);
    let place = PlaceOptions { weight: 1.0, translation: true, only: true, ..PlaceOptions::OFF };
    let opts = TrainOptions { batch: 8, optimizer: OptimizerKind::adam(2e-3), d_lr: 2e-3, place, ..Default::default() };
    let mut t = Trainer::new(Gan::new(PLACE_CFG, 3, Backend::Cpu).unwrap(), a, b, opts).unwrap();
    let values = |ps: Vec<loopgan::tape::Param>| -> Vec<Vec<f32>> {
        ps.iter().map(|p| p.borrow().value.to_vec().unwrap()).collect()
    };
    let (g0, db0, da0) = (values(t.gan.generator_params()), values(t.gan.d_b.params()), values(t.gan.d_a.params()));
    let losses: Vec<_> = (0..30).map(|_| t.train_step().unwrap()).collect();
    assert_eq!(values(t.gan.generator_params()), g0, "the generators moved");
    assert_eq!(values(t.gan.d_b.params()), db0, "d_b moved");
    assert_ne!(values(t.gan.d_a.params()), da0, "d_a did not learn");
    let l = &losses[0];
    assert_eq!((l.g_total, l.d_a, l.d_b, l.cycle_a), (0.0, 0.0, 0.0, 0.0), "{l:?}");
    let mean = |ls: &[loopgan::train::Losses]| ls.iter().map(|l| l.place).sum::<f32>() / ls.len() as f32;
    let (start, end) = (mean(&losses[..5]), mean(&losses[25..]));
    assert!(end < 0.8 * start, "place loss {start} → {end} did not fall");
    assert_eq!(t.opt_g.steps, t.opt_d.steps);
}
