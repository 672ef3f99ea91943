//! `loopgan synth`: render the synthetic two-season route.

use super::args::parse_size;
use loopgan::data::synth::{self, SynthConfig};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 1000)]
    frames: usize,
    /// Frame size WIDTHxHEIGHT.
    #[arg(long, default_value = "64x32", value_parser = parse_size)]
    size: (usize, usize),
    /// 1 (grey) or 3 (colour).
    #[arg(long, default_value_t = 1)]
    channels: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let Args { out, frames, size, channels, seed } = self;
        let cfg = SynthConfig { frames, width: size.0, height: size.1, channels, seed };
        let _out = loopgan::output::claim(&[loopgan::output::Output::Folder("--out", &out)], &[])?;
        let t = std::time::Instant::now();
        synth::write(&cfg, &out)?;
        println!(
            "wrote {frames} frame pairs ({}x{}, {channels} channel{}) to {}/summer and {}/winter in {:.1} s",
            size.0,
            size.1,
            if channels == 1 { "" } else { "s" },
            out.display(),
            out.display(),
            t.elapsed().as_secs_f64()
        );
        Ok(())
    }
}
