//! The commands: one file each, holding its arguments and the calls into the library;
//! `args.rs` has what several commands share.

mod adapters;
mod args;
mod audit;
mod bench;
mod demo;
mod eval;
mod experiment;
mod features;
mod index;
mod matching;
mod seal;
mod seqslam;
mod synth;
mod train;
mod translate;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "loopgan",
    version,
    about = "Place recognition across seasons with coupled GANs on hand-written WGSL kernels"
)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render the synthetic two-season route: OUT/summer and OUT/winter, frame-aligned.
    Synth(synth::Args),
    /// List the GPU adapters wgpu sees, in the order loopgan prefers them.
    Adapters,
    /// Check every kernel, forward and backward, against a reference.
    Audit(audit::Args),
    /// Baselines that need no checkpoint: pixel and patchnorm cosine matching, SeqSLAM on raw queries.
    Seqslam(seqslam::Args),
    /// Every place-recognition method with a checkpoint: report.json, report.md, figures.
    Eval(eval::Args),
    /// Train the coupled GANs on two unpaired folders (A: summer, B: winter).
    Train(train::Args),
    /// The paper's protocol on a frame-aligned route: split, train, evaluate every method.
    Experiment(experiment::Args),
    /// The main job on real frames that ship with loopgan (a Nordland sample): a model trained
    /// for a few minutes, every method evaluated; prints the headline table.
    Demo(demo::Args),
    /// Translate a folder with a checkpoint's generator (batch norm on running statistics).
    Translate(translate::Args),
    /// Time every kernel at the model's shapes, a training step and inference; memory of training.
    Bench(bench::Args),
    /// Describe a folder with a discriminator's fc1 features (safetensors `features` [N, F]).
    Features(features::Args),
    /// Describe a reference traverse once with a checkpoint: a map file for `loopgan match`.
    Index(index::Args),
    /// Match a stream of query frames against a map, one frame at a time: matches.csv.
    Match(matching::Args),
    /// Write a model checkpoint without a checksum (another tool's) again with one, after
    /// checking that it is a whole loopgan model.
    Seal(seal::Args),
}

impl Cli {
    /// Runs the command.
    pub fn run(self) -> anyhow::Result<()> {
        match self.cmd {
            Cmd::Synth(a) => a.run(),
            Cmd::Adapters => adapters::run(),
            Cmd::Audit(a) => a.run(),
            Cmd::Seqslam(a) => a.run(),
            Cmd::Eval(a) => a.run(),
            Cmd::Train(a) => a.run(),
            Cmd::Experiment(a) => a.run(),
            Cmd::Demo(a) => a.run(),
            Cmd::Translate(a) => a.run(),
            Cmd::Bench(a) => a.run(),
            Cmd::Features(a) => a.run(),
            Cmd::Index(a) => a.run(),
            Cmd::Match(a) => a.run(),
            Cmd::Seal(a) => a.run(),
        }
    }
}
