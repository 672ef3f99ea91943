//! `loopgan demo`: the main job on an embedded route: the Nordland sample, or `--synthetic`.

use super::args::resolve;
use loopgan::experiment::demo::{self, Route};
use loopgan::place::BackendChoice;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run folder (the training run, the report; the synthetic route's frames).
    #[arg(long, default_value = "demo-run")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendChoice,
    /// Length of training in nominal minutes, about one each on a busy 2-core machine: 125
    /// steps of batch 32 on the Nordland sample, 250 of batch 16 on the synthetic route (a
    /// fixed step count, so the CPU backend's report is the same everywhere).
    #[arg(long, default_value_t = demo::MINUTES)]
    minutes: f64,
    /// The embedded synthetic route instead of the Nordland sample (real frames, data/nordland_sample).
    #[arg(long)]
    synthetic: bool,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let backend = resolve(self.backend)?;
        let route = if self.synthetic { Route::Synthetic } else { Route::Nordland };
        let e = demo::prepare_on(route, &self.out, backend, self.minutes)?;
        eprintln!("{}", route.describe(&e));
        super::experiment::run_experiment(&e)
    }
}
