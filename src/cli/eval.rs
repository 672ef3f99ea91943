//! `loopgan eval`: every place-recognition method with a checkpoint.

use super::args::{print_outcome, PlaceArgs};
use loopgan::place::gan;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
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
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let _out = self.place.claim(&[("--checkpoint", self.checkpoint.as_path())])?;
        let cfg = self.place.config(self.seq)?;
        let t = std::time::Instant::now();
        let names: Vec<&str> = match self.methods.as_deref() {
            None => gan::DEFAULT_METHODS.to_vec(),
            Some([all]) if all == "all" => gan::METHODS.to_vec(),
            Some(m) => m.iter().map(String::as_str).collect(),
        };
        print_outcome(&gan::run_methods(&self.checkpoint, &cfg, &names)?, t);
        Ok(())
    }
}
