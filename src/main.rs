//! The `loopgan` command line: parses, calls the library, prints.

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use loopgan::audit::{self, golden, Report};
use loopgan::bench;
use loopgan::data::image_io;
use loopgan::data::FrameRange;
use loopgan::experiment;
use loopgan::infer;
use loopgan::place::{self, baseline, BackendChoice};
use loopgan::train::augment::Policy;
use loopgan::train::session::{self, Settings, TrainSpec};
use loopgan::{gpu, Backend};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

/// Prints a place-recognition run's table and files.
fn print_outcome(o: &baseline::Outcome, started: std::time::Instant) {
    if o.skipped > 0 {
        eprintln!("skipped {} unreadable images (--skip-bad)", o.skipped);
    }
    println!(
        "{} queries, {} references after the motion filter; tolerance ±{}; {:.1} s",
        o.report.queries,
        o.report.references,
        o.report.tolerance,
        started.elapsed().as_secs_f64()
    );
    print!("{}", o.report.table());
    let times: Vec<String> = o.results.iter().map(|m| format!("{} {} {:.1} s", m.method, m.seq, m.seconds)).collect();
    eprintln!("time per method and length: {}", times.join(", "));
    println!("wrote:");
    for f in &o.files {
        println!("  {}", f.display());
    }
}

fn skipped_note(n: usize) -> String {
    if n > 0 {
        format!(" ({n} unreadable images skipped)")
    } else {
        String::new()
    }
}

#[derive(Parser)]
#[command(
    name = "loopgan",
    version,
    about = "Place recognition across seasons with coupled GANs on hand-written WGSL kernels"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AuditBackend {
    Gpu,
    Cpu,
    All,
}

/// A DiffAugment policy, e.g. `color,translation,cutout`.
fn parse_policy(s: &str) -> Result<Policy, String> {
    Policy::parse(s).map_err(|e| e.to_string())
}

/// `WIDTHxHEIGHT`, e.g. `64x32`.
fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("size {s:?} must look like 64x32 (WIDTHxHEIGHT)"))?;
    let num =
        |v: &str| v.trim().parse::<usize>().map_err(|_| format!("size {s:?} must look like 64x32 (WIDTHxHEIGHT)"));
    Ok((num(w)?, num(h)?))
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PlaceBackend {
    /// A real GPU if there is one, else the CPU (on lavapipe the CPU is faster).
    Auto,
    Gpu,
    Cpu,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render the synthetic two-season route: OUT/summer and OUT/winter, frame-aligned.
    Synth {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1000)]
        frames: usize,
        /// Frame size WIDTHxHEIGHT.
        #[arg(long, default_value = "64x32", value_parser = parse_size)]
        size: (usize, usize),
        /// 1 (grey) or 3 (colour).
        #[arg(long, default_value_t = 1)]
        channels: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// List the GPU adapters wgpu sees, in the order loopgan prefers them.
    Adapters,
    /// Check every kernel, forward and backward, against a reference.
    Audit {
        /// gpu: the WGSL kernels against the CPU backend; cpu: the CPU backend against direct f64 loops.
        #[arg(long, value_enum, default_value = "gpu")]
        backend: AuditBackend,
        /// Also check every *.safetensors golden case in this folder (DESIGN.md §9).
        #[arg(long)]
        golden: Option<PathBuf>,
        /// Write the results as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Batch size of the model-shape cases (the model trains at 64).
        #[arg(long, default_value_t = 4)]
        batch: usize,
        /// Skip the generated kernel table (only with --golden).
        #[arg(long)]
        golden_only: bool,
    },
    /// Baselines that need no checkpoint: pixel and patchnorm cosine matching, SeqSLAM on raw queries.
    Seqslam {
        /// Sequence lengths n for pixel and patchnorm (concatenated descriptors).
        #[arg(long, default_value = "1,10", value_delimiter = ',')]
        seq: Vec<usize>,
        #[command(flatten)]
        place: PlaceArgs,
    },
    /// Every place-recognition method with a checkpoint: report.json, report.md, figures.
    Eval {
        #[arg(long)]
        checkpoint: PathBuf,
        /// Sequence lengths n for the cosine methods (pixel, patchnorm, pixel-generated, gan-features, ...).
        #[arg(long, default_value = "1,5,10,20", value_delimiter = ',')]
        seq: Vec<usize>,
        /// These methods (comma-separated names, or `all`; default: the README's default set).
        #[arg(long, value_delimiter = ',')]
        methods: Option<Vec<String>>,
        #[command(flatten)]
        place: PlaceArgs,
    },
    /// Train the coupled GANs on two unpaired folders (A: summer, B: winter).
    Train {
        #[arg(long)]
        a: PathBuf,
        #[arg(long)]
        b: PathBuf,
        /// The run folder: checkpoint.safetensors, losses.csv, samples/, losses.png.
        #[arg(long)]
        out: PathBuf,
        /// Total steps of the run (a resumed run continues up to this count; default: the
        /// recipe's, or no limit with --minutes).
        #[arg(long)]
        steps: Option<u64>,
        /// Only frames FIRST..=LAST (1-based, sorted order) of each folder.
        #[arg(long)]
        frames: Option<FrameRange>,
        /// Frames of A only (overrides --frames; e.g. the Nordland split's summer part).
        #[arg(long)]
        frames_a: Option<FrameRange>,
        /// Frames of B only (overrides --frames).
        #[arg(long)]
        frames_b: Option<FrameRange>,
        /// Validation frame pairs FIRST:LAST (A and B must then be frame-aligned): evaluated every
        /// --eval-every steps into val.csv, the best kept as best.safetensors.
        #[arg(long)]
        val: Option<FrameRange>,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The paper's protocol on a frame-aligned route: split, train, evaluate every method.
    Experiment {
        /// The route: DATA/summer and DATA/winter, frame-aligned (the Nordland layout).
        #[arg(long)]
        data: PathBuf,
        /// The run folder: the training run's files, then report.md, report.json and the figures.
        #[arg(long)]
        out: PathBuf,
        /// Test frames (default: the first quarter of the route).
        #[arg(long)]
        test: Option<FrameRange>,
        /// Summer frames to train on (default: the first half of what follows the validation frames).
        #[arg(long)]
        train_a: Option<FrameRange>,
        /// Winter frames to train on (default: the second half of what follows the validation frames).
        #[arg(long)]
        train_b: Option<FrameRange>,
        /// Frame pairs the checkpoint is chosen on, disjoint from the test (default: the tenth
        /// of the route after the test, trained on in neither season).
        #[arg(long)]
        val: Option<FrameRange>,
        /// Total steps of the run (a resumed run continues up to this count; default: the
        /// recipe's, or no limit with --minutes).
        #[arg(long)]
        steps: Option<u64>,
        /// Also stop after this many minutes of training (in this invocation).
        #[arg(long)]
        minutes: Option<f64>,
        /// Sequence lengths n for the cosine methods.
        #[arg(long, default_value = "1,5,10,20", value_delimiter = ',')]
        seq: Vec<usize>,
        /// SeqSLAM trajectory lengths ds (default: the sequence lengths above 1).
        #[arg(long, value_delimiter = ',')]
        ds: Option<Vec<usize>>,
        /// A match is correct within ± this many frames.
        #[arg(long, default_value_t = 1)]
        tolerance: usize,
        /// SeqSLAM on patch-normalised values rounded to 1/16 and stored as bytes: ~3× faster
        /// on the CPU; the matches may differ from OpenSeqSLAM's f32 ones (see the README).
        #[arg(long)]
        quantise: bool,
        #[command(flatten)]
        run: RunArgs,
    },
    /// The main job on the embedded default: a synthetic route, a model trained for a few
    /// minutes, every method evaluated; prints the headline table.
    Demo {
        /// The run folder (the route's frames, the training run, the report).
        #[arg(long, default_value = "demo-run")]
        out: PathBuf,
        #[arg(long, value_enum, default_value = "auto")]
        backend: PlaceBackend,
        /// Length of training in nominal minutes: 250 steps each, about a minute on a busy
        /// 2-core machine (a fixed step count, so the CPU backend's report is the same everywhere).
        #[arg(long, default_value_t = loopgan::experiment::demo::MINUTES)]
        minutes: f64,
    },
    /// Translate a folder with a checkpoint's generator (batch norm on running statistics).
    Translate {
        #[arg(long, value_enum)]
        direction: DirectionArg,
        /// Output folder: one PNG per input, same file names.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        io: InferArgs,
    },
    /// Time every kernel at the model's shapes, a training step and inference; memory of training.
    Bench {
        /// cpu, gpu (the adapter loopgan picks) or all (cpu, then gpu, in one run).
        #[arg(long, value_enum, default_value = "cpu")]
        backend: AuditBackend,
        /// Images per domain per training step, per inference call, and N of every kernel.
        #[arg(long, default_value_t = 16)]
        batch: usize,
        /// Model image size WIDTHxHEIGHT, multiples of 16.
        #[arg(long, default_value = "64x64", value_parser = parse_size)]
        size: (usize, usize),
        /// 1 (grey) or 3 (colour).
        #[arg(long, default_value_t = 3)]
        channels: usize,
        #[arg(long, default_value_t = 64)]
        base_channels: usize,
        #[arg(long, default_value_t = 512)]
        feature_dim: usize,
        /// Timed runs of each measurement (the median is reported), after one warm-up run.
        #[arg(long, default_value_t = 5)]
        reps: usize,
        /// Memory growth check: run --memory-warmup steps, then this many, reading memory after each part (0: skip).
        #[arg(long, default_value_t = 0)]
        memory_steps: usize,
        /// Training steps of the growth check before its first reading.
        #[arg(long, default_value_t = bench::GROWTH_WARMUP_STEPS)]
        memory_warmup: usize,
        /// Seeds the weights and the random images.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write the results as JSON ({"runs": [...]}, one run per backend) to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Describe a folder with a discriminator's fc1 features (safetensors `features` [N, F]).
    Features {
        /// Which discriminator: d_a or d_b.
        #[arg(long, value_enum)]
        domain: DomainArg,
        /// Translate first (b2a: winter frames into summer before d_a).
        #[arg(long, value_enum)]
        translate: Option<DirectionArg>,
        /// The safetensors file to write.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        io: InferArgs,
    },
}

/// What place recognition reads and writes (`seqslam`, `eval`).
#[derive(clap::Args)]
struct PlaceArgs {
    /// Folder of query frames (winter).
    #[arg(long)]
    query: PathBuf,
    /// Folder of reference frames (summer, the map), frame-aligned with the queries.
    #[arg(long)]
    reference: PathBuf,
    /// SeqSLAM trajectory lengths ds.
    #[arg(long, default_value = "10", value_delimiter = ',')]
    ds: Vec<usize>,
    /// A match is correct within ± this many frames.
    #[arg(long, default_value_t = 1)]
    tolerance: usize,
    /// SeqSLAM on patch-normalised values rounded to 1/16 and stored as bytes: ~3× faster
    /// on the CPU; the matches may differ from OpenSeqSLAM's f32 ones (see the README).
    #[arg(long)]
    quantise: bool,
    /// Only frames FIRST..=LAST (1-based positions in sorted file-name order) of each folder.
    #[arg(long)]
    frames: Option<FrameRange>,
    /// Skip (and count) images that do not decode instead of failing.
    #[arg(long)]
    skip_bad: bool,
    #[arg(long, value_enum, default_value = "auto")]
    backend: PlaceBackend,
    /// Folder for report.json, report.md and the figures.
    #[arg(long)]
    out: PathBuf,
}

impl PlaceArgs {
    fn config(self, seqs: Vec<usize>) -> anyhow::Result<baseline::Config> {
        let PlaceArgs { query, reference, ds, tolerance, quantise, frames, skip_bad, backend, out } = self;
        Ok(baseline::Config {
            query,
            reference,
            seqs,
            ds,
            tolerance,
            quantise,
            frames,
            skip_bad,
            backend: resolve(backend)?,
            out,
        })
    }
}

/// The model and training settings `train` and `experiment` share.
#[derive(clap::Args)]
struct RunArgs {
    /// A named set of defaults for every setting below: loopgan (the project's best on real
    /// frames) or paper (Latif et al.'s DiscoGAN recipe); flags override it.
    #[arg(long, value_enum)]
    recipe: Option<RecipeArg>,
    /// Model image size WIDTHxHEIGHT, multiples of 16 (default: the frames' size, or the checkpoint's).
    #[arg(long, value_parser = parse_size)]
    size: Option<(usize, usize)>,
    /// 1 (grey) or 3 (colour) (default: grey for grey frames, or the checkpoint's).
    #[arg(long)]
    channels: Option<usize>,
    /// w: channel counts w, 2w, 4w, 8w (default: the recipe's, or the checkpoint's).
    #[arg(long)]
    base_channels: Option<usize>,
    /// F: the descriptor length (default: the recipe's, or the checkpoint's).
    #[arg(long)]
    feature_dim: Option<usize>,
    /// Images per domain per step (default: the recipe's, or the resumed run's).
    #[arg(long)]
    batch: Option<usize>,
    /// Learning rate (of both networks unless --d-lr is given; default 2e-4, or the resumed run's).
    #[arg(long)]
    lr: Option<f32>,
    /// The discriminators' learning rate (default: --lr).
    #[arg(long)]
    d_lr: Option<f32>,
    /// adam (β 0.5/0.999, ε 1e-8) or sgd (default adam, or the resumed run's).
    #[arg(long, value_enum)]
    optimizer: Option<OptimizerArg>,
    /// L2 weight decay added to the gradients (default 0, or the resumed run's).
    #[arg(long)]
    weight_decay: Option<f32>,
    /// The adversarial loss: bce (the paper's) or lsgan (least squares).
    #[arg(long, value_enum)]
    gan_loss: Option<GanLossArg>,
    /// λ, the weight of the cycle-consistency terms (default: the recipe's, or the resumed run's).
    #[arg(long)]
    cycle_weight: Option<f32>,
    /// The distance of the cycle (and identity) terms: mse (the paper's) or l1.
    #[arg(long, value_enum)]
    cycle_loss: Option<ReconArg>,
    /// Weight of the identity terms |g_ab(b) − b| + |g_ba(a) − a| (0: off).
    #[arg(long)]
    identity_weight: Option<f32>,
    /// Past fakes the discriminators also see (CycleGAN's image pool uses 50; 0: off).
    #[arg(long)]
    pool: Option<usize>,
    /// Differentiable augmentation of every discriminator input (DiffAugment): `none` or a
    /// comma-separated list of color, translation, cutout.
    #[arg(long, value_parser = parse_policy)]
    augment: Option<Policy>,
    /// Weight of the structure terms: the cycle distance between the patch-normalised
    /// translation and its input, both directions (0: off).
    #[arg(long)]
    structure_weight: Option<f32>,
    /// Start from this checkpoint's weights (its config decides the model).
    #[arg(long)]
    init: Option<PathBuf>,
    /// Continue the run in --out: its step count and optimizer state.
    #[arg(long)]
    resume: bool,
    #[arg(long, value_enum, default_value = "auto")]
    backend: PlaceBackend,
    /// Seeds the initial weights and the batch order (default 1, or the resumed run's).
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    skip_bad: bool,
    /// A sample grid every this many steps (0: only at the end).
    #[arg(long, default_value_t = 100)]
    sample_every: u64,
    /// The checkpoint and losses.png every this many steps (0: only at the end).
    #[arg(long, default_value_t = 100)]
    checkpoint_every: u64,
    /// Evaluate on the validation frames every this many steps (and at the end; 0: only at the end).
    #[arg(long, default_value_t = 100)]
    eval_every: u64,
}

impl RunArgs {
    /// The training run on folders `a`, `b` into `out`.
    fn spec(
        self,
        (a, b, out): (PathBuf, PathBuf, PathBuf),
        steps: Option<u64>,
        frames: [Option<FrameRange>; 2],
        val: Option<FrameRange>,
    ) -> anyhow::Result<TrainSpec> {
        let RunArgs {
            recipe,
            size,
            channels,
            base_channels,
            feature_dim,
            batch,
            lr,
            d_lr,
            optimizer,
            weight_decay,
            gan_loss,
            cycle_weight,
            cycle_loss,
            identity_weight,
            pool,
            augment,
            structure_weight,
            init,
            resume,
            backend,
            seed,
            skip_bad,
            sample_every,
            checkpoint_every,
            eval_every,
        } = self;
        if init.is_some() && resume {
            bail!("--init and --resume exclude each other: --resume continues the run in --out");
        }
        let settings = Settings {
            recipe: recipe.map(|r| match r {
                RecipeArg::Loopgan => "loopgan",
                RecipeArg::Paper => "paper",
            }),
            batch,
            optimizer: optimizer.map(|o| match o {
                OptimizerArg::Adam => "adam",
                OptimizerArg::Sgd => "sgd",
            }),
            lr,
            d_lr,
            weight_decay,
            gan_loss: gan_loss.map(|g| match g {
                GanLossArg::Bce => "bce",
                GanLossArg::Lsgan => "lsgan",
            }),
            cycle_weight,
            recon: cycle_loss.map(|r| match r {
                ReconArg::Mse => "mse",
                ReconArg::L1 => "l1",
            }),
            identity_weight,
            pool,
            augment,
            structure_weight,
            seed,
        };
        Ok(TrainSpec {
            a,
            b,
            out,
            size,
            channels,
            base_channels,
            feature_dim,
            steps,
            settings,
            init,
            resume,
            backend: resolve(backend)?,
            frames_a: frames[0],
            frames_b: frames[1],
            skip_bad,
            sample_every,
            checkpoint_every,
            val,
            eval_every,
            time_limit: None,
        })
    }
}

/// What inference from a checkpoint reads.
#[derive(clap::Args)]
struct InferArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    #[arg(long)]
    input: PathBuf,
    /// Only frames FIRST..=LAST (1-based, sorted order).
    #[arg(long)]
    frames: Option<FrameRange>,
    #[arg(long)]
    skip_bad: bool,
    #[arg(long, value_enum, default_value = "auto")]
    backend: PlaceBackend,
}

impl InferArgs {
    /// The checkpoint's model and the input folder at its size, in [−1, 1].
    fn load(&self) -> anyhow::Result<(loopgan::nn::model::Gan, loopgan::data::Domain, Vec<String>, usize)> {
        let gan = loopgan::nn::model::Gan::load(&self.checkpoint, resolve(self.backend)?)?.0;
        let (d, names, skipped) =
            loopgan::data::domain::load(&self.input, gan.config.image_shape(), self.frames, self.skip_bad)?;
        Ok((gan, d, names, skipped))
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum RecipeArg {
    Loopgan,
    Paper,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum GanLossArg {
    Bce,
    Lsgan,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ReconArg {
    Mse,
    L1,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OptimizerArg {
    Adam,
    Sgd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DirectionArg {
    A2b,
    B2a,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DomainArg {
    A,
    B,
}

impl DirectionArg {
    fn direction(self) -> infer::Direction {
        match self {
            DirectionArg::A2b => infer::Direction::AToB,
            DirectionArg::B2a => infer::Direction::BToA,
        }
    }
}

fn resolve(backend: PlaceBackend) -> anyhow::Result<Backend> {
    let choice = match backend {
        PlaceBackend::Auto => BackendChoice::Auto,
        PlaceBackend::Gpu => BackendChoice::Gpu,
        PlaceBackend::Cpu => BackendChoice::Cpu,
    };
    let backend = place::resolve_backend(choice)?;
    if backend == Backend::Gpu {
        eprintln!("backend: gpu ({})", gpu::context()?.adapter_name());
    } else {
        eprintln!(
            "backend: cpu ({} threads, sgemm path {})",
            rayon::current_num_threads(),
            loopgan::cpu::gemm::active_isa().describe()
        );
    }
    Ok(backend)
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Runs a training session with a progress bar and Ctrl-C handling; prints how it went.
fn train(spec: TrainSpec) -> anyhow::Result<session::Summary> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130); // a second Ctrl-C: leave now
        }
        eprintln!("\nCtrl-C: finishing this step and writing the checkpoint (again to quit at once)");
    })
    .context("installing the Ctrl-C handler")?;
    // a time-limited run shows time, not steps: its step count is not known ahead
    let bar = match spec.time_limit {
        Some(limit) => ProgressBar::new(limit.as_secs().max(1)).with_style(
            ProgressStyle::with_template("{bar:30} {msg}  [{elapsed_precise} of {len} s]").expect("valid template"),
        ),
        None => ProgressBar::new(spec.steps.unwrap_or(0)).with_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]")
                .expect("valid template"),
        ),
    };
    let started = std::time::Instant::now();
    let summary = session::run(&spec, &STOP, |r| {
        if spec.time_limit.is_none() {
            bar.set_length(r.total);
        }
        bar.set_position(if spec.time_limit.is_some() { started.elapsed().as_secs() } else { r.step });
        let l = &r.losses;
        bar.set_message(format!(
            "step {}  G {:.3} (adv {:.3}+{:.3}, cycle {:.4}+{:.4})  D {:.3}  {:.1} img/s",
            r.step, l.g_total, l.g_adv_ab, l.g_adv_ba, l.cycle_a, l.cycle_b, l.d_total, r.images_per_s
        ));
    });
    bar.finish_and_clear();
    let summary = summary?;
    let c = summary.config;
    println!(
        "{} steps {}..{} of a {}x{}x{} model (base {}, features {}, batch {}, {} lr {}) in {:.1} s{}",
        if summary.interrupted { "interrupted after" } else { "trained" },
        summary.first_step,
        summary.last_step,
        c.image_channels,
        c.image_height,
        c.image_width,
        c.base_channels,
        c.feature_dim,
        summary.options.batch,
        summary.options.optimizer.name(),
        summary.options.optimizer.lr(),
        summary.seconds,
        if summary.skipped > 0 { format!(" ({} unreadable images skipped)", summary.skipped) } else { String::new() }
    );
    if let Some(l) = summary.last_losses {
        println!(
            "last losses: G {:.4} (adv {:.4} + {:.4}, cycle {:.4} + {:.4}), D {:.4} (d_a {:.4}, d_b {:.4})",
            l.g_total, l.g_adv_ab, l.g_adv_ba, l.cycle_a, l.cycle_b, l.d_total, l.d_a, l.d_b
        );
    }
    println!("run folder: {} (checkpoint.safetensors, losses.csv, losses.png, samples/)", spec.out.display());
    Ok(summary)
}

/// `--minutes M` as a duration (checked by [`experiment::check_minutes`]).
fn minutes_to_duration(minutes: f64) -> anyhow::Result<std::time::Duration> {
    Ok(std::time::Duration::from_secs_f64(experiment::check_minutes(minutes)? * 60.0))
}

/// Trains, then (unless interrupted) evaluates every method and prints the headline table.
fn run_experiment(e: &experiment::Experiment) -> anyhow::Result<()> {
    let summary = train(e.train.clone())?;
    if summary.interrupted {
        println!("interrupted before the evaluation; continue with the same command and --resume");
        return Ok(());
    }
    let t = std::time::Instant::now();
    if let Some(b) = &summary.best {
        println!(
            "validation (frames {}, score = mean R@1 of {}): best {:.3} at step {} -> best.safetensors",
            e.split.val,
            loopgan::train::validate::column_labels().join(", "),
            b.score,
            b.step
        );
    }
    eprintln!("evaluating every method on the test frames {} with {}", e.split.test, e.checkpoint().display());
    let o = experiment::evaluate(e)?;
    print_outcome(&o, t);
    println!("\n{}", experiment::headline(&o.report));
    println!("report: {}", e.train.out.join("report.md").display());
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // a forced sgemm path that does not exist here is an error, not a silent fallback
    loopgan::cpu::gemm::isa_from_env()?;
    match cli.cmd {
        Cmd::Train { a, b, out, steps, frames, frames_a, frames_b, val, run } => {
            train(run.spec((a, b, out), steps, [frames_a.or(frames), frames_b.or(frames)], val)?).map(|_| ())
        }
        Cmd::Experiment {
            data,
            out,
            test,
            train_a,
            train_b,
            val,
            steps,
            minutes,
            seq,
            ds,
            tolerance,
            quantise,
            run,
        } => {
            let (summer, winter) = (data.join("summer"), data.join("winter"));
            let split = experiment::resolve_split(&summer, &winter, [test, train_a, train_b, val])?;
            eprintln!("split: {}", split.describe());
            let frames = [Some(split.train_a), Some(split.train_b)];
            let mut spec = run.spec((summer, winter, out), steps, frames, Some(split.val))?;
            spec.time_limit = minutes.map(minutes_to_duration).transpose()?;
            let ds = ds.unwrap_or_else(|| seq.iter().copied().filter(|&n| n > 1).collect());
            let e = experiment::Experiment { train: spec, split, seqs: seq, ds, tolerance, quantise };
            run_experiment(&e)
        }
        Cmd::Demo { out, backend, minutes } => {
            let backend = resolve(backend)?;
            let e = experiment::demo::prepare(&out, backend, minutes)?;
            eprintln!("synthetic route in {}; split: {}", out.join("route").display(), e.split.describe());
            run_experiment(&e)
        }
        Cmd::Translate { direction, out, io } => {
            let (mut gan, d, names, skipped) = io.load()?;
            let y = infer::translate_all(&mut gan, direction.direction(), &d)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let [c, h, w] = gan.config.image_shape();
            let len = c * h * w;
            for (i, name) in names.iter().enumerate() {
                let png = out.join(std::path::Path::new(name).with_extension("png"));
                if let Some(parent) = png.parent() {
                    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
                }
                let px = image_io::from_unit(&y[i * len..][..len]);
                image_io::save_png(&png, &px, c, h, w)?;
            }
            println!("translated {} images into {}{}", names.len(), out.display(), skipped_note(skipped));
            Ok(())
        }
        Cmd::Features { domain, translate, out, io } => {
            let (mut gan, mut d, names, skipped) = io.load()?;
            if let Some(t) = translate {
                d.data = infer::translate_all(&mut gan, t.direction(), &d)?;
            }
            let f = infer::describe_all(&mut gan, domain == DomainArg::A, &d)?;
            let dim = gan.config.feature_dim;
            let meta = vec![
                ("names".to_string(), serde_json::to_string(&names)?),
                ("domain".to_string(), if domain == DomainArg::A { "a" } else { "b" }.to_string()),
            ];
            loopgan::nn::checkpoint::save(
                &out,
                &[("features".to_string(), vec![names.len(), dim], f)],
                &serde_json::to_value(gan.config)?,
                0,
                &meta,
            )?;
            println!("wrote features [{}, {dim}] to {}{}", names.len(), out.display(), skipped_note(skipped));
            Ok(())
        }
        Cmd::Synth { out, frames, size, channels, seed } => {
            let cfg = loopgan::data::synth::SynthConfig { frames, width: size.0, height: size.1, channels, seed };
            let t = std::time::Instant::now();
            loopgan::data::synth::write(&cfg, &out)?;
            println!(
                "wrote {frames} frame pairs ({}x{}, {channels} channel{}) to {}/summer and {}/winter in {:.1} s",
                size.0,
                size.1,
                if channels == 1 { "" } else { "s" },
                out.display(),
                out.display(),
                t.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Cmd::Seqslam { seq, place } => {
            let cfg = place.config(seq)?;
            let t = std::time::Instant::now();
            print_outcome(&baseline::run(&cfg)?, t);
            Ok(())
        }
        Cmd::Eval { checkpoint, seq, methods, place } => {
            let cfg = place.config(seq)?;
            let t = std::time::Instant::now();
            let names: Vec<&str> = match methods.as_deref() {
                None => place::gan::DEFAULT_METHODS.to_vec(),
                Some([all]) if all == "all" => place::gan::METHODS.to_vec(),
                Some(m) => m.iter().map(String::as_str).collect(),
            };
            print_outcome(&place::gan::run_methods(&checkpoint, &cfg, &names)?, t);
            Ok(())
        }
        Cmd::Adapters => {
            let list = gpu::adapters();
            if list.is_empty() {
                println!("no adapters: install a Vulkan driver (`apt-get install mesa-vulkan-drivers` gives lavapipe) or use --backend cpu");
            }
            for (i, a) in list.iter().enumerate() {
                println!(
                    "{i}: {} ({:?}, {:?}, driver {} {})",
                    a.name, a.backend, a.device_type, a.driver, a.driver_info
                );
            }
            if let Ok(ctx) = gpu::context() {
                println!("chosen: {} (set LOOPGAN_ADAPTER=<part of a name> to force another)", ctx.adapter_name());
            }
            Ok(())
        }
        Cmd::Bench {
            backend,
            batch,
            size,
            channels,
            base_channels,
            feature_dim,
            reps,
            memory_steps,
            memory_warmup,
            seed,
            json,
        } => {
            let cfg = bench::BenchConfig {
                model: loopgan::nn::model::ModelConfig {
                    image_channels: channels,
                    image_height: size.1,
                    image_width: size.0,
                    base_channels,
                    feature_dim,
                },
                batch,
                reps,
                memory_steps,
                memory_warmup,
                seed,
            };
            cfg.validate()?;
            let backends: Vec<Backend> = match backend {
                AuditBackend::Cpu => vec![Backend::Cpu],
                AuditBackend::Gpu => vec![Backend::Gpu],
                AuditBackend::All => vec![Backend::Cpu, Backend::Gpu],
            };
            if backends.contains(&Backend::Gpu) {
                gpu::context().context("benchmarking the GPU backend (use --backend cpu for the CPU only)")?;
            }
            let mut report = bench::Report::default();
            for b in backends {
                let run = bench::run(&cfg, b, &mut |what| eprintln!("bench {b}: {what}"))?;
                print!("{}", run.table());
                report.runs.push(run);
            }
            if let Some(path) = json {
                let text = serde_json::to_string_pretty(&report)?;
                std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {}", path.display());
            }
            Ok(())
        }
        Cmd::Audit { backend, golden, json, batch, golden_only } => {
            if golden_only && golden.is_none() {
                bail!("--golden-only needs --golden DIR");
            }
            if batch == 0 {
                bail!("--batch must be at least 1");
            }
            let backends: Vec<Backend> = match backend {
                AuditBackend::Gpu => vec![Backend::Gpu],
                AuditBackend::Cpu => vec![Backend::Cpu],
                AuditBackend::All => vec![Backend::Gpu, Backend::Cpu],
            };
            let mut report = Report::default();
            if backends.contains(&Backend::Gpu) {
                let ctx = gpu::context()
                    .context("auditing the GPU backend (use --backend cpu to audit only the CPU reference)")?;
                report.adapter = Some(ctx.adapter_name());
                eprintln!("adapter: {}", ctx.adapter_name());
            }
            if backends.contains(&Backend::Cpu) {
                eprintln!("sgemm path: {}", loopgan::cpu::gemm::active_isa().describe());
            }
            let cases = if golden_only { Vec::new() } else { audit::kernel_cases(batch) };
            for &b in &backends {
                for (i, (name, case)) in cases.iter().enumerate() {
                    report.kernels.extend(audit::check_case(name, case, 1000 + i as u64, b));
                }
            }
            if let Some(dir) = &golden {
                let loaded = golden::list(dir)?.iter().map(|p| golden::load(p)).collect::<Result<Vec<_>, _>>()?;
                for &b in &backends {
                    for case in &loaded {
                        report.golden.extend(audit::check_golden(case, b));
                    }
                }
            }
            print!("{}", report.table());
            if let Some(path) = json {
                let text = serde_json::to_string_pretty(&report.to_json())?;
                std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {}", path.display());
            }
            if !report.pass() {
                std::process::exit(1);
            }
            Ok(())
        }
    }
}
