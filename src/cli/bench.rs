//! `loopgan bench`: every kernel at the model's shapes, a training step and inference.

use super::args::{parse_size, Backends};
use anyhow::Context;
use loopgan::nn::model::ModelConfig;
use loopgan::{bench, gpu, Backend};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// cpu, gpu (the adapter loopgan picks) or all (cpu, then gpu, in one run).
    #[arg(long, value_enum, default_value = "cpu")]
    backend: Backends,
    /// Images per domain per training step, per inference call, and N of every kernel.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Model image size WIDTHxHEIGHT, multiples of 16.
    #[arg(long, default_value = "64x64", value_parser = parse_size)]
    size: (usize, usize),
    /// 1 (grey) or 3 (colour).
    #[arg(long, default_value_t = 3)]
    channels: usize,
    #[arg(long, default_value_t = 64)]
    base_channels: usize,
    #[arg(long, default_value_t = 512)]
    feature_dim: usize,
    /// Timed runs of each measurement (the median is reported), after one warm-up run.
    #[arg(long, default_value_t = 5)]
    reps: usize,
    /// Memory growth check: run --memory-warmup steps, then this many, reading memory after each part (0: skip).
    #[arg(long, default_value_t = 0)]
    memory_steps: usize,
    /// Training steps of the growth check before its first reading.
    #[arg(long, default_value_t = bench::GROWTH_WARMUP_STEPS)]
    memory_warmup: usize,
    /// Seeds the weights and the random images.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the results as JSON ({"runs": [...]}, one run per backend) to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let cfg = bench::BenchConfig {
            model: ModelConfig::without_place_head(self.channels, self.size, self.base_channels, self.feature_dim),
            batch: self.batch,
            reps: self.reps,
            memory_steps: self.memory_steps,
            memory_warmup: self.memory_warmup,
            seed: self.seed,
        };
        cfg.validate()?;
        let backends = self.backend.list([Backend::Cpu, Backend::Gpu]);
        if backends.contains(&Backend::Gpu) {
            gpu::context().context("benchmarking the GPU backend (use --backend cpu for the CPU only)")?;
        }
        let mut report = bench::Report::default();
        for b in backends {
            let run = bench::run(&cfg, b, &mut |what| eprintln!("bench {b}: {what}"))?;
            print!("{}", run.table());
            report.runs.push(run);
        }
        if let Some(path) = &self.json {
            let text = serde_json::to_string_pretty(&report)?;
            loopgan::output::write_atomic(path, text.as_bytes())?;
            eprintln!("wrote {}", path.display());
        }
        Ok(())
    }
}
