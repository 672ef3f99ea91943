//! `loopgan train`: the coupled GANs on two unpaired folders, with a progress bar and
//! Ctrl-C that ends the run with a checkpoint.

use super::args::{print_training, with_progress, RunArgs};
use loopgan::data::FrameRange;
use loopgan::train::session;
use std::path::PathBuf;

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
        let spec = run.spec((a, b, out), steps, [frames_a.or(frames), frames_b.or(frames)], val)?;
        let summary = with_progress(&spec, |stop, on_step| session::run(&spec, stop, on_step))?;
        print_training(&spec, &summary);
        Ok(())
    }
}
