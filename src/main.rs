//! The `loopgan` command line: parses the arguments and runs the command (src/cli/).

mod cli;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    loopgan::gpu::quiet_window_system_probe();
    let cli = cli::Cli::parse();
    // a forced sgemm path that does not exist here is an error, not a silent fallback
    loopgan::cpu::gemm::isa_from_env()?;
    cli.run()
}
