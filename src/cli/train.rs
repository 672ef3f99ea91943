//! `loopgan train`: the coupled GANs on two unpaired folders, with a progress bar and
//! Ctrl-C that ends the run with a checkpoint.

use super::args::RunArgs;
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use loopgan::data::FrameRange;
use loopgan::train::session::{self, TrainSpec};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

#[derive(clap::Args)]
pub struct Args {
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
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let Args { a, b, out, steps, frames, frames_a, frames_b, val, run } = self;
        let mut inputs = vec![("--a", a.as_path()), ("--b", b.as_path())];
        inputs.extend(run.init().map(|i| ("--init", i)));
        let _out = loopgan::output::claim(&[loopgan::output::Output::RunFolder("--out", &out)], &inputs)?;
        train(run.spec((a, b, out), steps, [frames_a.or(frames), frames_b.or(frames)], val)?).map(|_| ())
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Runs a training run with a progress bar and Ctrl-C handling; prints how it went.
pub fn train(spec: TrainSpec) -> anyhow::Result<session::Summary> {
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
        super::args::skipped_note(summary.skipped)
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
