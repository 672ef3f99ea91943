//! `loopgan seal`: a model checkpoint without a checksum (another tool's) written again with one.

use loopgan::nn::model::Gan;
use loopgan::output::{claim, Output};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The checkpoint without a checksum (e.g. a model whose optimizer state a script stripped).
    #[arg(long)]
    checkpoint: PathBuf,
    /// The checked copy to write; the other commands take it.
    #[arg(long)]
    out: PathBuf,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let _out = claim(&[Output::File("--out", &self.out)], &[("--checkpoint", &self.checkpoint)])?;
        let (gan, ck) = Gan::seal(&self.checkpoint, &self.out)?;
        let [c, h, w] = gan.config.image_shape();
        println!(
            "wrote {}: {} tensors of a {c}x{h}x{w} model (base {}, features {}{}), step {}, with its checksum",
            self.out.display(),
            ck.tensors.len(),
            gan.config.base_channels,
            gan.config.feature_dim,
            if gan.config.place_dim > 0 { ", a place head" } else { "" },
            ck.step
        );
        Ok(())
    }
}
