//! `loopgan experiment`: the paper's protocol on a frame-aligned route.

use super::args::{print_outcome, RunArgs};
use loopgan::data::FrameRange;
use loopgan::experiment::{self, Experiment};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let Args { data, out, test, train_a, train_b, val, steps, minutes, seq, ds, tolerance, quantise, run } = self;
        let (summer, winter) = (data.join("summer"), data.join("winter"));
        let split = experiment::resolve_split(&summer, &winter, [test, train_a, train_b, val])?;
        eprintln!("split: {}", split.describe());
        let frames = [Some(split.train_a), Some(split.train_b)];
        let mut spec = run.spec((summer, winter, out), steps, frames, Some(split.val))?;
        spec.time_limit = minutes
            .map(|m| experiment::check_minutes(m).map(|m| std::time::Duration::from_secs_f64(m * 60.0)))
            .transpose()?;
        let ds = ds.unwrap_or_else(|| seq.iter().copied().filter(|&n| n > 1).collect());
        run_experiment(&Experiment { train: spec, split, seqs: seq, ds, tolerance, quantise })
    }
}

/// Trains, then (unless interrupted) evaluates every method and prints the headline table.
pub fn run_experiment(e: &Experiment) -> anyhow::Result<()> {
    let summary = super::train::train(e.train.clone())?;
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
