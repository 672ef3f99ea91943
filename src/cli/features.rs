//! `loopgan features`: a folder described by a discriminator's fc1 features.

use super::args::{skipped_note, InferArgs};
use loopgan::infer::{self, Direction, FeaturesFile, Side};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Which discriminator: d_a or d_b.
    #[arg(long, value_enum)]
    domain: Side,
    /// Translate first (b2a: winter frames into summer before d_a).
    #[arg(long, value_enum)]
    translate: Option<Direction>,
    /// The safetensors file to write.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    io: InferArgs,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let inputs = [("--checkpoint", self.io.checkpoint.as_path()), ("--input", self.io.input.as_path())];
        let _out = loopgan::output::claim(&[loopgan::output::Output::File("--out", &self.out)], &inputs)?;
        let (mut gan, mut d, names, skipped) = self.io.load()?;
        if let Some(t) = self.translate {
            d.data = infer::translate_all(&mut gan, t, &d)?;
        }
        let features = infer::describe_all(&mut gan, self.domain == Side::A, &d)?;
        let file = FeaturesFile { names, side: self.domain, dim: gan.config.feature_dim, features };
        file.save(&self.out, &serde_json::to_value(gan.config)?)?;
        println!(
            "wrote features [{}, {}] to {}{}",
            file.names.len(),
            file.dim,
            self.out.display(),
            skipped_note(skipped)
        );
        Ok(())
    }
}
