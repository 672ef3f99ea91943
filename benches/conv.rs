//! Conv GFLOP/s on both backends, side by side in one run, at the model's layers
//! (batch 64, base 64, 3×64×64): forward, input gradient, weight gradient.
//! `cargo bench --bench conv [-- LAYER… [--direct]]` (layer names: enc1 … enc4; default
//! enc3, the 128→256 layer). `--direct` adds rows for the implicit-GEMM / gather kernels
//! (`gpu::conv::direct_*`, one timed run each) next to the default explicit-GEMM ones, so
//! both are measured in the same conditions. GPU timings wait for the device before the
//! clock stops.

use loopgan::shape::{Conv2d, ConvGeom};
use loopgan::{gpu, ops, Backend, Tensor};

fn layer(name: &str) -> Option<(Vec<usize>, Vec<usize>)> {
    let (ci, co, h) = match name {
        "enc1" => (3, 64, 64),
        "enc2" => (64, 128, 32),
        "enc3" => (128, 256, 16),
        "enc4" => (256, 512, 8),
        _ => return None,
    };
    Some((vec![64, ci, h, h], vec![co, ci, 4, 4]))
}

/// Median seconds of `reps` runs of `f` after one warm-up, waiting for the device.
fn time(backend: Backend, reps: usize, mut f: impl FnMut()) -> f64 {
    loopgan::bench::timing::median_seconds(backend, reps, || {
        f();
        Ok(())
    })
    .unwrap()
}

fn main() {
    let names: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    let names = if names.is_empty() { vec!["enc3".to_string()] } else { names };
    let with_direct = std::env::args().any(|a| a == "--direct");
    let mut backends = vec![Backend::Cpu];
    match gpu::context() {
        Ok(ctx) => {
            println!("GPU adapter: {}", ctx.adapter_name());
            backends.push(Backend::Gpu);
        }
        Err(e) => println!("GPU skipped: {e}"),
    }
    println!("CPU: {} rayon threads", rayon::current_num_threads());
    println!("{:<6} {:<10} {:<16} {:>10} {:>10}", "layer", "on", "direction", "ms", "GFLOP/s");
    for name in &names {
        let Some((xs, ws)) = layer(name) else {
            eprintln!("unknown layer {name}; use enc1..enc4");
            std::process::exit(2);
        };
        let p = Conv2d::new(2, 1);
        let g = ConvGeom::conv2d(&xs, &ws, None, &p).unwrap();
        let flops = 2.0 * g.macs() as f64;
        let mut rates = Vec::new();
        for &b in &backends {
            let n = |s: &[usize]| s.iter().product::<usize>();
            let x = Tensor::new(&xs, (0..n(&xs)).map(|i| (i % 13) as f32 * 0.1 - 0.6).collect(), b).unwrap();
            let w = Tensor::new(&ws, (0..n(&ws)).map(|i| (i % 7) as f32 * 0.01 - 0.03).collect(), b).unwrap();
            let dy = Tensor::new(&g.out_shape(), vec![0.01; n(&g.out_shape())], b).unwrap();
            let reps = if b == Backend::Gpu { 3 } else { 5 };
            let fwd = time(b, reps, || drop(ops::conv2d(&x, &w, None, &p).unwrap()));
            let dgrad = time(b, reps, || drop(ops::conv2d_grad_input(&xs, &w, &dy, &p).unwrap()));
            let wgrad = time(b, reps, || drop(ops::conv2d_grad_weight(&x, &dy, &ws, &p).unwrap()));
            for (dir, s) in [("forward", fwd), ("input grad", dgrad), ("weight grad", wgrad)] {
                println!("{name:<6} {b:<10} {dir:<16} {:>10.2} {:>10.2}", s * 1e3, flops / s / 1e9);
            }
            rates.push((b, flops / fwd / 1e9));
            if b == Backend::Gpu && with_direct {
                let ctx = gpu::context().unwrap();
                let (xb, wb, dyb) = (x.gpu_buffer().unwrap(), w.gpu_buffer().unwrap(), dy.gpu_buffer().unwrap());
                let fwd = time(b, 1, || drop(gpu::conv::direct_forward(ctx, &g, xb, wb, None)));
                let dgrad = time(b, 1, || drop(gpu::conv::direct_backward_data(ctx, &g, dyb, wb, None)));
                let wgrad = time(b, 1, || drop(gpu::conv::direct_backward_filter(ctx, &g, xb, dyb)));
                for (dir, s) in [("forward", fwd), ("input grad", dgrad), ("weight grad", wgrad)] {
                    println!("{name:<6} {:<10} {dir:<16} {:>10.2} {:>10.2}", "gpu-direct", s * 1e3, flops / s / 1e9);
                }
            }
        }
        if let [(_, c), (_, g)] = rates[..] {
            println!("{name}: forward GPU/CPU rate ratio {:.3}", g / c);
        }
    }
}
