//! `loopgan bench` through the binary at a tiny model: the JSON document's keys,
//! that every kernel of the model was timed (each shape once), that the numbers
//! are sane (positive, finite, images/s = batch / seconds per step), and that the
//! GPU buffer pool does not grow over training steps after the warm-up. No timing
//! is asserted. Runs the CPU backend, and with `--backend all` the GPU too when there
//! is an adapter (`LOOPGAN_REQUIRE_GPU=1` makes a missing one a failure).

mod common;

use common::{loopgan, text};
use serde_json::Value;
use std::collections::HashSet;

/// A short growth check: lavapipe takes ~0.2 s for even this tiny model's step.
const MEMORY_WARMUP: u64 = 2;
const MEMORY_STEPS: u64 = 6;
/// Timed runs of each measurement (`--reps`).
const REPS: usize = 1;

/// The 13 op directions the model runs, as `kernels[].name`.
const NAMES: [&str; 13] = [
    "conv2d_forward",
    "conv2d_grad_input",
    "conv2d_grad_weight",
    "conv_transpose2d_forward",
    "conv_transpose2d_grad_input",
    "conv_transpose2d_grad_weight",
    "batch_norm2d_forward",
    "batch_norm2d_backward",
    "leaky_relu_forward",
    "leaky_relu_backward",
    "linear_forward",
    "linear_grad_input",
    "linear_grad_weight",
];

fn positive(v: &Value, what: &str) -> f64 {
    let x = v.as_f64().unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite() && x > 0.0, "{what} = {x}");
    x
}

fn check_run(run: &Value, backend: &str) {
    for key in ["backend", "adapter", "config", "kernels", "train_step", "inference", "memory", "cpu", "machine"] {
        assert!(run.get(key).is_some(), "{backend} run lacks `{key}`: {run}");
    }
    assert_eq!(run["backend"], backend);
    // on Linux the run says what else the machine did: two shares of the CPUs' time
    if cfg!(target_os = "linux") {
        for key in ["steal", "others"] {
            let v = run["machine"][key].as_f64().unwrap_or_else(|| panic!("machine.{key} missing: {run}"));
            assert!((0.0..=1.0).contains(&v), "machine.{key} = {v} is not a share");
        }
    }
    assert!(!run["adapter"].as_str().unwrap().is_empty());

    let kernels = run["kernels"].as_array().unwrap();
    let mut seen = HashSet::new();
    for k in kernels {
        for key in ["name", "shape", "layers", "ms", "gflops", "gbps"] {
            assert!(k.get(key).is_some(), "kernel lacks `{key}`: {k}");
        }
        let (name, shape) = (k["name"].as_str().unwrap(), k["shape"].as_str().unwrap());
        assert!(seen.insert((name, shape)), "{name} at {shape} timed twice");
        positive(&k["ms"], &format!("{backend} {name} {shape} ms"));
        assert!(!k["layers"].as_array().unwrap().is_empty(), "{k}");
        let rates: Vec<&Value> = [&k["gflops"], &k["gbps"]].into_iter().filter(|v| !v.is_null()).collect();
        assert!(!rates.is_empty(), "{name} has neither GFLOP/s nor GB/s");
        for r in rates {
            positive(r, &format!("{backend} {name} rate"));
        }
    }
    let count = |n: &str| kernels.iter().filter(|k| k["name"] == n).count();
    for n in NAMES {
        assert!(count(n) > 0, "{backend}: no {n} kernel");
    }
    // four encoder convs, four decoder convs; six batch norms on four distinct shapes
    assert_eq!(count("conv2d_grad_weight"), 4);
    assert_eq!(count("conv_transpose2d_forward"), 4);
    assert_eq!(count("batch_norm2d_forward"), 4);
    assert!(kernels
        .iter()
        .filter(|k| k["name"].as_str().unwrap().starts_with("conv"))
        .all(|k| k["gflops"].is_number()));
    let merged = kernels.iter().find(|k| k["name"] == "batch_norm2d_backward").unwrap();
    assert_eq!(merged["layers"], serde_json::json!(["enc2", "dec2"]), "{merged}");
    assert_eq!(count("sgemm"), usize::from(backend == "cpu"), "sgemm is the CPU run's reference");

    let t = &run["train_step"];
    assert_eq!(t["batch"], 2);
    let s = positive(&t["seconds_per_step"], "seconds_per_step");
    positive(&t["first_step_seconds"], "first_step_seconds");
    let ips = positive(&t["images_per_s"], "images_per_s");
    assert!((ips - 2.0 / s).abs() <= 1e-9 * ips, "images_per_s {ips} != batch / {s}");
    positive(&run["inference"]["ms_per_image"], "ms_per_image");
    positive(&t["gflop_per_step"], "gflop_per_step");
    positive(&t["effective_gflops"], "effective_gflops");
    // the breakdown: the ops of a step, their shares adding up to the profiled step
    let rows = t["breakdown"].as_array().unwrap();
    let ops: HashSet<&str> = rows.iter().map(|r| r["op"].as_str().unwrap()).collect();
    for op in [
        "conv2d_forward",
        "conv2d_grad_weight",
        "conv_transpose2d_forward",
        "batch_norm2d_act_forward",
        "adam",
        "other",
    ] {
        assert!(ops.contains(op), "{backend} breakdown lacks {op}: {ops:?}");
    }
    let share: f64 = rows.iter().map(|r| r["share"].as_f64().unwrap()).sum();
    assert!((share - 1.0).abs() < 1e-6, "{backend} shares add up to {share}");
    // CPU use: the process's CPU seconds per wall second, per op and over the profiled
    // steps (other threads of the test process count too, so no upper bound here)
    assert!(t["threads"].as_u64().unwrap() >= 1, "{t}");
    if cfg!(target_os = "linux") {
        positive(&t["profiled_cpu_use"], "profiled_cpu_use");
        for r in rows {
            let u = r["cpu_use"].as_f64().unwrap_or_else(|| panic!("{backend}: no cpu_use in {r}"));
            assert!(u.is_finite() && u >= 0.0, "{backend}: cpu_use {u} in {r}");
        }
    }
    if backend == "cpu" {
        let c = &run["cpu"];
        assert!(["AVX-512F", "AVX2+FMA", "scalar"].contains(&c["sgemm_isa"].as_str().unwrap()), "{c}");
        let best = positive(&c["sgemm_gflops"], "cpu.sgemm_gflops");
        positive(&c["step_fraction_of_sgemm"], "cpu.step_fraction_of_sgemm");
        // the reference is the run's best sgemm reading: before the step, after the kernels,
        // and beside each paired step; the step's fraction is of that
        let nums = |v: &Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
        let runs = nums(&c["sgemm_runs_gflops"]);
        assert_eq!(runs.len(), 2, "{c}");
        let paired = nums(&t["paired"]["sgemm_gflops"]);
        assert!(!paired.is_empty(), "{}", t["paired"]);
        let readings: Vec<f64> = runs.iter().chain(&paired).copied().collect();
        assert!(readings.iter().all(|&g| g > 0.0) && readings.iter().cloned().fold(0.0, f64::max) == best, "{c}");
        let fraction = c["step_fraction_of_sgemm"].as_f64().unwrap();
        let effective = t["effective_gflops"].as_f64().unwrap();
        assert!((fraction - effective / best).abs() <= 1e-12, "{c}");
        // every FLOP the step counts goes through the metered sgemm
        let g = &t["gemm"];
        let share = positive(&g["thread_share"], "train_step.gemm.thread_share");
        assert!(share <= 1.0 + 1e-9, "GEMM thread time exceeds the step's: {g}");
        positive(&g["gflops_per_thread"], "train_step.gemm.gflops_per_thread");
        let (gemm_flop, step_flop) = (g["gflop_per_step"].as_f64().unwrap(), t["gflop_per_step"].as_f64().unwrap());
        assert!((gemm_flop - step_flop).abs() <= 1e-9 * step_flop, "GEMM {gemm_flop} vs step {step_flop} GFLOP");
        positive(&c["gemm_fraction_of_sgemm"], "cpu.gemm_fraction_of_sgemm");
        // shape by shape: distinct shapes that add up to the totals, each one's FLOPs 2·m·n·k a call
        let shapes = g["shapes"].as_array().unwrap();
        assert!(!shapes.is_empty(), "{g}");
        let f = |r: &Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("no {k} in {r}"));
        let key =
            |r: &Value| (r["m"].clone(), r["n"].clone(), r["k"].clone(), r["layout"].clone(), r["threads"].clone());
        let mut keys: Vec<String> = shapes.iter().map(|r| format!("{:?}", key(r))).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), shapes.len(), "a shape listed twice: {g}");
        let (calls, share): (f64, f64) = shapes
            .iter()
            .map(|r| (f(r, "calls_per_step"), f(r, "share_of_gemm")))
            .fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        assert!((calls - f(g, "calls_per_step")).abs() < 1e-9 * calls, "calls {calls} vs {g}");
        assert!((share - 1.0).abs() < 1e-9, "shares add up to {share}: {g}");
        let flop: f64 =
            shapes.iter().map(|r| 2.0 * f(r, "m") * f(r, "n") * f(r, "k") * f(r, "calls_per_step") / 1e9).sum();
        assert!((flop - gemm_flop).abs() <= 1e-9 * gemm_flop, "shapes' {flop} vs {gemm_flop} GFLOP");
        // the fc1 forward of the test's model (batch 2, 8 features): x[2, in]·W[8, in]ᵀ
        let fc1 = shapes.iter().find(|r| r["m"] == 2 && r["n"] == 8 && r["layout"] == "a·bT");
        assert!(fc1.is_some_and(|r| f(r, "k") >= 8.0), "no fc1 forward among {g}");
        let mut previous = f64::INFINITY;
        for r in shapes {
            assert!(["a·b", "aT·b", "a·bT", "aT·bT"].contains(&r["layout"].as_str().unwrap()), "{r}");
            let ms = f(r, "thread_ms_per_step");
            assert!(ms <= previous, "not the most thread time first: {g}");
            previous = ms;
            // rate × thread time gives the shape's FLOPs back
            let gflop = 2.0 * f(r, "m") * f(r, "n") * f(r, "k") * f(r, "calls_per_step") / 1e9;
            if ms > 0.0 {
                let back = f(r, "gflops_per_thread") * ms / 1e3;
                assert!((back - gflop).abs() <= 1e-9 * gflop, "{r}");
            }
        }
        // paired: `reps` more steps, each with an sgemm reading right after it and its
        // effective rate over that reading
        let p = &t["paired"];
        let arr = |k: &str| -> Vec<f64> { p[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
        let (secs, beside, fractions) = (arr("step_seconds"), arr("sgemm_gflops"), arr("fractions"));
        assert_eq!((secs.len(), beside.len(), fractions.len()), (REPS, REPS, REPS), "one reading per step: {p}");
        for ((s, g), f) in secs.iter().zip(&beside).zip(&fractions) {
            assert!(*s > 0.0 && *g > 0.0, "{p}");
            let want = step_flop / s / g;
            assert!((f - want).abs() <= 1e-9 * want, "fraction {f} != {step_flop} GFLOP / {s} s / {g} GFLOP/s");
        }
        let mut sorted = fractions.clone();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(p["median_fraction"].as_f64().unwrap(), sorted[REPS / 2], "{p}");
        // the conv passes between the GEMMs: each metered, distinct, a fraction of the
        // threads' time; every conv forward unrolls its input and every weight gradient too
        let passes = t["passes"].as_array().unwrap();
        let names: Vec<&str> = passes.iter().map(|r| r["pass"].as_str().unwrap()).collect();
        let distinct: HashSet<&str> = names.iter().copied().collect();
        assert_eq!(distinct.len(), names.len(), "a pass listed twice: {names:?}");
        for name in ["im2col", "im2row"] {
            assert!(distinct.contains(name), "no {name} among the passes {names:?}");
        }
        assert!(distinct.contains("col2im") || distinct.contains("row2im"), "no input gradient pass: {names:?}");
        for r in passes {
            let share = f(r, "share");
            assert!(f(r, "calls_per_step") > 0.0 && share > 0.0 && share <= 1.0, "{r}");
            let back = share * t["profiled_seconds_per_step"].as_f64().unwrap() * 1e3 * t["threads"].as_f64().unwrap();
            assert!((back - f(r, "thread_ms_per_step")).abs() <= 1e-6 * back, "{r}");
        }
    } else {
        assert!(run["cpu"].is_null(), "a GPU run has no cpu object");
        assert!(t["gemm"].is_null(), "a GPU run has no sgemm meter: {t}");
        assert!(t["paired"].is_null(), "a GPU run has no paired sgemm: {t}");
        assert_eq!(t["passes"].as_array().map(Vec::len), Some(0), "a GPU run has no CPU conv passes: {t}");
    }

    let m = &run["memory"];
    for key in ["rss_peak_bytes", "rss_bytes", "gpu_pool_bytes", "gpu_pool_peak_bytes", "growth"] {
        assert!(m.get(key).is_some(), "memory lacks `{key}`: {m}");
    }
    if cfg!(target_os = "linux") {
        positive(&m["rss_peak_bytes"], "rss_peak_bytes");
        positive(&m["rss_bytes"], "rss_bytes");
    }
    let g = &m["growth"];
    assert_eq!(g["warmup_steps"], MEMORY_WARMUP);
    assert_eq!(g["steps"], MEMORY_STEPS);
    if backend == "gpu" {
        positive(&m["gpu_pool_bytes"], "gpu_pool_bytes");
        assert_eq!(g["gpu_pool_growth_bytes"], 0, "the GPU pool grew after the warm-up: {g}");
        assert_eq!(g["gpu_pool_after_steps_bytes"], g["gpu_pool_after_warmup_bytes"]);
    } else {
        assert!(m["gpu_pool_bytes"].is_null() && g["gpu_pool_growth_bytes"].is_null(), "{m}");
    }
}

#[test]
fn bench_times_every_kernel_step_and_memory() {
    let backend = if common::gpu_available() { "all" } else { "cpu" };
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("bench.json");
    let (warmup, steps) = (MEMORY_WARMUP.to_string(), MEMORY_STEPS.to_string());
    let o = loopgan(&[
        "bench",
        "--backend",
        backend,
        "--channels",
        "1",
        "--size",
        "32x16",
        "--base-channels",
        "4",
        "--feature-dim",
        "8",
        "--batch",
        "2",
        "--reps",
        &REPS.to_string(),
        "--memory-steps",
        &steps,
        "--memory-warmup",
        &warmup,
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("conv2d_grad_weight") && stdout.contains("train step:"), "{stdout}");
    assert!(stdout.contains("GEMM shape by shape"), "{stdout}");
    if cfg!(target_os = "linux") {
        assert!(stdout.contains("machine during the run: the hypervisor took"), "{stdout}");
    }
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = doc["runs"].as_array().unwrap();
    let want: &[&str] = if backend == "all" { &["cpu", "gpu"] } else { &["cpu"] };
    assert_eq!(runs.len(), want.len());
    for (run, b) in runs.iter().zip(want) {
        check_run(run, b);
    }
}

#[test]
fn bench_refuses_bad_sizes_before_running() {
    let o = loopgan(&["bench", "--size", "30x16"]);
    assert!(!o.status.success() && text(&o).contains("multiple of 16"), "{}", text(&o));
    let o = loopgan(&["bench", "--size", "16x16", "--batch", "1"]);
    assert!(!o.status.success() && text(&o).contains("--batch 2"), "{}", text(&o));
    let o = loopgan(&["bench", "--reps", "0"]);
    assert!(!o.status.success() && text(&o).contains("--reps"), "{}", text(&o));
}
