//! `loopgan demo`: the main job on the embedded default route.

use super::args::resolve;
use loopgan::experiment::demo;
use loopgan::place::BackendChoice;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run folder (the route's frames, the training run, the report).
    #[arg(long, default_value = "demo-run")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
    /// Length of training in nominal minutes: 250 steps each, about a minute on a busy
    /// 2-core machine (a fixed step count, so the CPU backend's report is the same everywhere).
    #[arg(long, default_value_t = demo::MINUTES)]
    minutes: f64,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let backend = resolve(self.backend)?;
        let e = demo::prepare(&self.out, backend, self.minutes)?;
        eprintln!("synthetic route in {}; split: {}", self.out.join("route").display(), e.split.describe());
        super::experiment::run_experiment(&e)
    }
}
