//! Recorded numbers do not depend on the thread count: the reductions behind validation's
//! collapse measure add in a fixed order however rayon splits the work, and `train --val`
//! writes the same `best.safetensors` on 1 and 2 threads.

mod common;

use common::text;
use loopgan::data::synth::{write, SynthConfig};
use loopgan::data::Domain;
use loopgan::place::collapse::{ordered_mean, Collapse};
use std::path::Path;

/// `f` in a pool of each of these thread counts: uneven splits of the work included.
const THREADS: [usize; 5] = [1, 2, 3, 5, 8];

fn in_pools<T: Send>(f: impl Fn() -> T + Sync) -> Vec<T> {
    THREADS.iter().map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(&f)).collect()
}

/// Deterministic values spread over many magnitudes, so that a change of the order of the
/// additions shows in the last bits of a sum.
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let u = (x >> 40) as f32 / (1u64 << 24) as f32; // [0, 1)
            let scale = [1.0, 1e-3, 7.0, 0.31][(x >> 20) as usize % 4];
            (u * 2.0 - 1.0) * scale
        })
        .collect()
}

#[test]
fn ordered_mean_adds_in_order() {
    let v = [1e16, 1.0, -1e16, 1.0];
    // ((1e16 + 1) − 1e16) + 1 = 1 in f64 (1e16 + 1 rounds to 1e16); pairwise, (1e16 + 1) + (1 − 1e16) = 0
    assert_eq!(ordered_mean(&v), 0.25);
    assert_eq!(ordered_mean(&[0.5, 0.25]), 0.375);
}

#[test]
fn the_collapse_measure_has_the_same_bits_on_any_thread_count() {
    // 64 frames (the most the spread compares): 2016 pairs for rayon to split
    let (n, shape) = (64, [1, 16, 24]);
    let len = 16 * 24;
    let x = Domain { data: values(n * len, 1), n, shape };
    let g = Domain { data: values(n * len, 2).iter().map(|v| v * 0.5).collect(), n, shape };
    let got = in_pools(|| {
        let c = Collapse::measure(&x, &g).unwrap();
        (c.spread.to_bits(), c.structure.to_bits())
    });
    assert!(got.iter().all(|b| *b == got[0]), "spread and structure bits by thread count {THREADS:?}: {got:x?}");
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `train --val` on a tiny route with `threads` rayon threads (set on the child process).
fn train_on(threads: usize, a: &Path, b: &Path, out: &Path) -> std::process::Output {
    let args = [
        "train",
        "--a",
        p(a),
        "--b",
        p(b),
        "--out",
        p(out),
        "--backend",
        "cpu",
        "--size",
        "32x16",
        "--channels",
        "1",
        "--base-channels",
        "4",
        "--feature-dim",
        "8",
        "--batch",
        "4",
        "--val",
        "1:40",
        "--eval-every",
        "1",
        "--steps",
        "2",
        "--sample-every",
        "0",
    ];
    std::process::Command::new(env!("CARGO_BIN_EXE_loopgan"))
        .args(args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output()
        .unwrap()
}

#[test]
fn train_val_writes_the_same_best_checkpoint_on_one_and_two_threads() {
    let tmp = tempfile::tempdir().unwrap();
    let route = tmp.path().join("route");
    write(&SynthConfig { frames: 40, width: 32, height: 16, channels: 1, seed: 5 }, &route).unwrap();
    let (a, b) = (route.join("summer"), route.join("winter"));
    let mut files = Vec::new();
    for threads in [1, 2] {
        let out = tmp.path().join(format!("run{threads}"));
        let o = train_on(threads, &a, &b, &out);
        assert!(o.status.success(), "{threads} threads: {}", text(&o));
        let read = |name: &str| std::fs::read(out.join(name)).unwrap();
        files.push((read("checkpoint.safetensors"), read("best.safetensors"), read("val.csv")));
    }
    let (one, two) = (&files[0], &files[1]);
    assert!(one.0 == two.0, "checkpoint.safetensors differs between 1 and 2 threads");
    assert!(
        one.2 == two.2,
        "val.csv differs:\n{}\n{}",
        String::from_utf8_lossy(&one.2),
        String::from_utf8_lossy(&two.2)
    );
    let spread = |bytes: &[u8]| {
        let path = tmp.path().join("best.safetensors");
        std::fs::write(&path, bytes).unwrap();
        loopgan::nn::checkpoint::load(&path).unwrap().config["val_spread"].clone()
    };
    assert!(
        one.1 == two.1,
        "best.safetensors differs between 1 and 2 threads (val_spread {} and {})",
        spread(&one.1),
        spread(&two.1)
    );
}
