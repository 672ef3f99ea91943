//! `loopgan audit`: every kernel, forward and backward, against a reference; exit 1 on a failure.

use super::args::Backends;
use anyhow::Context;
use loopgan::output::Output;
use loopgan::{audit, gpu, Backend};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// gpu: the WGSL kernels against the CPU backend; cpu: the CPU backend against direct f64 loops.
    #[arg(long, value_enum, default_value = "gpu")]
    backend: Backends,
    /// Also check every *.safetensors golden case in this folder (format: README, `loopgan audit`).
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
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        let inputs: Vec<(&str, &std::path::Path)> = self.golden.iter().map(|g| ("--golden", g.as_path())).collect();
        let outputs: Vec<Output> = self.json.iter().map(|j| Output::File("--json", j.as_path())).collect();
        let _out = loopgan::output::claim(&outputs, &inputs)?;
        let backends = self.backend.list([Backend::Gpu, Backend::Cpu]);
        let mut adapter = None;
        if backends.contains(&Backend::Gpu) {
            let ctx = gpu::context()
                .context("auditing the GPU backend (use --backend cpu to audit only the CPU reference)")?;
            adapter = Some(ctx.adapter_name());
            eprintln!("adapter: {}", ctx.adapter_name());
        }
        if backends.contains(&Backend::Cpu) {
            eprintln!("sgemm path: {}", loopgan::cpu::gemm::active_isa().describe());
        }
        let mut report = audit::run(&backends, self.batch, self.golden.as_deref(), self.golden_only)?;
        report.adapter = adapter;
        print!("{}", report.table());
        if let Some(path) = &self.json {
            let text = serde_json::to_string_pretty(&report.to_json())?;
            loopgan::output::write_atomic(path, text.as_bytes())?;
            eprintln!("wrote {}", path.display());
        }
        if !report.pass() {
            std::process::exit(1);
        }
        Ok(())
    }
}
