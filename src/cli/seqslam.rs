//! `loopgan seqslam`: the baselines that need no checkpoint.

use super::args::{print_outcome, PlaceArgs};
use loopgan::place::baseline;

#[derive(clap::Args)]
pub struct Args {
    /// Sequence lengths n for pixel and patchnorm (concatenated descriptors).
    #[arg(long, default_value = "1,10", value_delimiter = ',')]
    seq: Vec<usize>,
    #[command(flatten)]
    place: PlaceArgs,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let _out = self.place.claim(&[])?;
        let cfg = self.place.config(self.seq)?;
        let t = std::time::Instant::now();
        print_outcome(&baseline::run(&cfg)?, t);
        Ok(())
    }
}
