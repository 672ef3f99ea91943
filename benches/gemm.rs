//! GPU GEMM GFLOP/s at 1024³ (or `-- SIZE`): gemm.wgsl's register-blocked vec4 kernels
//! (4×4, 8×8, 16×16 per thread) next to linear.wgsl's strided scalar-load 4×4, so the rate
//! the conv GEMMs can reach on this adapter is known. `cargo bench --bench gemm [-- N]`.
//! Timings wait for the device before the clock stops.

use loopgan::gpu::{self, gemm};
use loopgan::Backend;

/// Median seconds of `reps` runs of `f` after one warm-up, waiting for the device.
fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    loopgan::bench::timing::median_seconds(Backend::Gpu, reps, || {
        f();
        Ok(())
    })
    .unwrap()
}

fn main() {
    let n: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(1024);
    let ctx = match gpu::context() {
        Ok(c) => c,
        Err(e) => {
            println!("GPU skipped: {e}");
            return;
        }
    };
    println!("GPU adapter: {}", ctx.adapter_name());
    let a = ctx.upload(&(0..n * n).map(|i| (i % 13) as f32 * 0.1 - 0.6).collect::<Vec<_>>());
    let b = ctx.upload(&(0..n * n).map(|i| (i % 7) as f32 * 0.01 - 0.03).collect::<Vec<_>>());
    let flops = 2.0 * (n * n * n) as f64;
    let d = gemm::Dims { m: n, n, r: n, mp: n, np: n };
    let blocks = [
        ("gemm.wgsl 4x4 vec4", gemm::Block::B4x4),
        ("gemm.wgsl 8x8 vec4", gemm::Block::B8x8),
        ("gemm.wgsl 16x16 vec4", gemm::Block::B16x16),
        ("gemm.wgsl 64x64 workgroup", gemm::Block::Wg64),
    ];
    for (name, block) in blocks {
        let s = time(3, || drop(gemm::gemm(ctx, block, d, &a, &b)));
        println!("{name:<28} {n}^3 {:>9.2} ms {:>8.2} GFLOP/s", s * 1e3, flops / s / 1e9);
    }
    let s = time(3, || drop(gpu::linear::forward(ctx, &a, &b, None, n, n, n)));
    println!("{:<28} {n}^3 {:>9.2} ms {:>8.2} GFLOP/s", "linear.wgsl 4x4 scalar", s * 1e3, flops / s / 1e9);
}
