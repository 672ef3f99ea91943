//! `loopgan translate`: a folder through a checkpoint's generator, one PNG per input.

use super::args::{skipped_note, InferArgs};
use anyhow::Context;
use loopgan::data::image_io;
use loopgan::infer::{self, Direction};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long, value_enum)]
    direction: Direction,
    /// Output folder: one PNG per input, same file names.
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    io: InferArgs,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let inputs = [("--input", self.io.input.as_path()), ("--checkpoint", self.io.checkpoint.as_path())];
        let _out = loopgan::output::claim(&[loopgan::output::Output::Folder("--out", &self.out)], &inputs)?;
        let (mut gan, d, names, skipped) = self.io.load()?;
        // refused before any work: two inputs that would write one file
        let paths = image_io::png_paths(&self.out, &names)?;
        let y = infer::translate_all(&mut gan, self.direction, &d)?;
        std::fs::create_dir_all(&self.out).with_context(|| format!("creating {}", self.out.display()))?;
        image_io::save_frames(&paths, &y, gan.config.image_shape())?;
        println!("translated {} images into {}{}", names.len(), self.out.display(), skipped_note(skipped));
        Ok(())
    }
}
