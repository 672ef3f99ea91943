//! The `loopgan` command line: parses, calls the library, prints.

use anyhow::{bail, Context};
use clap::{Parser, Subcommand, ValueEnum};
use loopgan::audit::{self, golden, Report};
use loopgan::data::FrameRange;
use loopgan::place::{self, baseline, BackendChoice};
use loopgan::{gpu, Backend};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "loopgan",
    version,
    about = "Place recognition across seasons with coupled GANs on hand-written WGSL kernels"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AuditBackend {
    Gpu,
    Cpu,
    All,
}

/// `WIDTHxHEIGHT`, e.g. `64x32`.
fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("size {s:?} must look like 64x32 (WIDTHxHEIGHT)"))?;
    let num =
        |v: &str| v.trim().parse::<usize>().map_err(|_| format!("size {s:?} must look like 64x32 (WIDTHxHEIGHT)"));
    Ok((num(w)?, num(h)?))
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PlaceBackend {
    /// A real GPU if there is one, else the CPU (on lavapipe the CPU is faster).
    Auto,
    Gpu,
    Cpu,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render the synthetic two-season route: OUT/summer and OUT/winter, frame-aligned.
    Synth {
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
    },
    /// List the GPU adapters wgpu sees, in the order loopgan prefers them.
    Adapters,
    /// Check every kernel, forward and backward, against a reference.
    Audit {
        /// gpu: the WGSL kernels against the CPU backend; cpu: the CPU backend against direct f64 loops.
        #[arg(long, value_enum, default_value = "gpu")]
        backend: AuditBackend,
        /// Also check every *.safetensors golden case in this folder (DESIGN.md §9).
        #[arg(long)]
        golden: Option<PathBuf>,
        /// Write the results as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Batch size of the model-shape cases (the model trains at 64).
        #[arg(long, default_value_t = 4)]
        batch: usize,
        /// Skip the generated kernel table (only with --golden).
        #[arg(long)]
        golden_only: bool,
    },
    /// Baselines that need no checkpoint: pixel and patchnorm cosine matching, SeqSLAM on raw queries.
    Seqslam {
        /// Folder of query frames (winter).
        #[arg(long)]
        query: PathBuf,
        /// Folder of reference frames (summer, the map), frame-aligned with the queries.
        #[arg(long)]
        reference: PathBuf,
        /// Sequence lengths n for pixel and patchnorm (concatenated descriptors).
        #[arg(long, default_value = "1,10", value_delimiter = ',')]
        seq: Vec<usize>,
        /// SeqSLAM trajectory lengths ds.
        #[arg(long, default_value = "10", value_delimiter = ',')]
        ds: Vec<usize>,
        /// A match is correct within ± this many frames.
        #[arg(long, default_value_t = 1)]
        tolerance: usize,
        /// Only frames FIRST..=LAST (1-based positions in sorted file-name order) of each folder.
        #[arg(long)]
        frames: Option<FrameRange>,
        /// Skip (and count) images that do not decode instead of failing.
        #[arg(long)]
        skip_bad: bool,
        #[arg(long, value_enum, default_value = "auto")]
        backend: PlaceBackend,
        /// Folder for report.json, report.md and the figures.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Synth { out, frames, size, channels, seed } => {
            let cfg = loopgan::data::synth::SynthConfig { frames, width: size.0, height: size.1, channels, seed };
            let t = std::time::Instant::now();
            loopgan::data::synth::write(&cfg, &out)?;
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
        Cmd::Seqslam { query, reference, seq, ds, tolerance, frames, skip_bad, backend, out } => {
            let choice = match backend {
                PlaceBackend::Auto => BackendChoice::Auto,
                PlaceBackend::Gpu => BackendChoice::Gpu,
                PlaceBackend::Cpu => BackendChoice::Cpu,
            };
            let backend = place::resolve_backend(choice)?;
            if backend == Backend::Gpu {
                eprintln!("backend: gpu ({})", gpu::context()?.adapter_name());
            } else {
                eprintln!("backend: cpu");
            }
            let cfg = baseline::Config { query, reference, seqs: seq, ds, tolerance, frames, skip_bad, backend, out };
            let t = std::time::Instant::now();
            let o = baseline::run(&cfg)?;
            if o.skipped > 0 {
                eprintln!("skipped {} unreadable images (--skip-bad)", o.skipped);
            }
            println!(
                "{} queries, {} references after the motion filter; tolerance ±{}; {:.1} s",
                o.report.queries,
                o.report.references,
                o.report.tolerance,
                t.elapsed().as_secs_f64()
            );
            print!("{}", o.report.table());
            println!("wrote:");
            for f in &o.files {
                println!("  {}", f.display());
            }
            Ok(())
        }
        Cmd::Adapters => {
            let list = gpu::adapters();
            if list.is_empty() {
                println!("no adapters: install a Vulkan driver (`apt-get install mesa-vulkan-drivers` gives lavapipe) or use --backend cpu");
            }
            for (i, a) in list.iter().enumerate() {
                println!(
                    "{i}: {} ({:?}, {:?}, driver {} {})",
                    a.name, a.backend, a.device_type, a.driver, a.driver_info
                );
            }
            if let Ok(ctx) = gpu::context() {
                println!("chosen: {} (set LOOPGAN_ADAPTER=<part of a name> to force another)", ctx.adapter_name());
            }
            Ok(())
        }
        Cmd::Audit { backend, golden, json, batch, golden_only } => {
            if golden_only && golden.is_none() {
                bail!("--golden-only needs --golden DIR");
            }
            if batch == 0 {
                bail!("--batch must be at least 1");
            }
            let backends: Vec<Backend> = match backend {
                AuditBackend::Gpu => vec![Backend::Gpu],
                AuditBackend::Cpu => vec![Backend::Cpu],
                AuditBackend::All => vec![Backend::Gpu, Backend::Cpu],
            };
            let mut report = Report::default();
            if backends.contains(&Backend::Gpu) {
                let ctx = gpu::context()
                    .context("auditing the GPU backend (use --backend cpu to audit only the CPU reference)")?;
                report.adapter = Some(ctx.adapter_name());
                eprintln!("adapter: {}", ctx.adapter_name());
            }
            let cases = if golden_only { Vec::new() } else { audit::kernel_cases(batch) };
            for &b in &backends {
                for (i, (name, case)) in cases.iter().enumerate() {
                    report.kernels.extend(audit::check_case(name, case, 1000 + i as u64, b));
                }
            }
            if let Some(dir) = &golden {
                let loaded = golden::list(dir)?.iter().map(|p| golden::load(p)).collect::<Result<Vec<_>, _>>()?;
                for &b in &backends {
                    for case in &loaded {
                        report.golden.extend(audit::check_golden(case, b));
                    }
                }
            }
            print!("{}", report.table());
            if let Some(path) = json {
                let text = serde_json::to_string_pretty(&report.to_json())?;
                std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
                eprintln!("wrote {}", path.display());
            }
            if !report.pass() {
                std::process::exit(1);
            }
            Ok(())
        }
    }
}
