//! SeqSLAM on the CPU at route scale: `cargo bench --bench seqslam [-- N]` runs the whole
//! `seqslam::seqslam` (patch normalisation, difference matrix, enhancement, trajectory
//! search) on N × N random 64×32 frames (default 4000), on f32 and then on quantised
//! frames (`--quantise`), and prints wall and CPU seconds, peak resident memory and the
//! wall time scaled to 28 000 × 28 000 (the work is quadratic in N); then the difference
//! matrix alone on each SIMD path this CPU has, f32 and quantised, alternated, for 512
//! queries × N references.

use loopgan::cpu::{difference, difference_u8, gemm::Isa};
use loopgan::place::{seqslam, Descriptors};
use loopgan::Backend;
use std::time::Instant;

/// User + system CPU seconds of this process so far.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = stat.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn peak_rss_gib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kb = status.lines().find(|l| l.starts_with("VmHWM")).and_then(|l| l.split_whitespace().nth(1));
    kb.and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0) / (1 << 20) as f64
}

fn frames(n: usize, seed: u64) -> Descriptors {
    let mut s = seed;
    let data = (0..n * 2048)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32 * 255.0
        })
        .collect();
    Descriptors { dim: 2048, data }
}

fn main() {
    let n: usize = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(4000);
    let (q, r) = (frames(n, 1), frames(n, 2));
    println!("SeqSLAM, {n} x {n} frames of 64x32, {} rayon threads", rayon::current_num_threads());
    for quantise in [false, true] {
        let p = seqslam::Params { quantise, ..Default::default() };
        let (t, c) = (Instant::now(), cpu_seconds());
        let out = seqslam::seqslam(&q, &r, (32, 64), &p, Backend::Cpu, None).unwrap();
        let (wall, cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
        let scale = (28000.0 / n as f64).powi(2);
        println!(
            "whole seqslam{}: {wall:.2} s wall, {cpu:.2} s CPU ({} matched); at 28000 x 28000: {:.0} s wall, {:.0} s CPU; \
             peak RSS so far {:.2} GiB",
            if quantise { " --quantise" } else { "" },
            out.matches.iter().flatten().count(),
            wall * scale,
            cpu * scale,
            peak_rss_gib()
        );
    }
    let nq = 512.min(n);
    let d = difference::matrix(q.rows(0..nq), &r.data, 2048);
    let t = Instant::now();
    let enh: Vec<Vec<f32>> = d.chunks(n).map(|c| seqslam::enhance_column(c, 10)).collect();
    let e = t.elapsed().as_secs_f64();
    let p = seqslam::Params::default();
    let t = Instant::now();
    for qi in 0..nq - p.ds {
        let cols: Vec<&[f32]> = (0..=p.ds).map(|k| enh[qi + k].as_slice()).collect();
        std::hint::black_box(seqslam::search(&cols, &p));
    }
    let s = t.elapsed().as_secs_f64();
    println!(
        "one thread, per query column of {n}: enhancement {:.1} µs, trajectory search {:.1} µs",
        e / nq as f64 * 1e6,
        s / (nq - p.ds) as f64 * 1e6
    );
    let norm = |d: &Descriptors| difference_u8::quantise(&seqslam::patch_normalise(d.rows(0..d.len()), 32, 64, 8));
    let (qu, ru) = (norm(&q), norm(&r));
    let cells = (nq * n) as f64;
    let rate = |what: &str, isa: Isa, s: f64| {
        println!(
            "{what} {nq} x {n} on the {:<8} path: {s:.3} s, {:.2} G|a-b| per s; 28000^2 would take {:.0} s",
            isa.describe(),
            cells * 2048.0 / s / 1e9,
            s * 28000.0 * 28000.0 / cells
        )
    };
    for isa in Isa::available() {
        let t = Instant::now();
        std::hint::black_box(difference::matrix_isa(isa, q.rows(0..nq), &r.data, 2048));
        rate("difference matrix", isa, t.elapsed().as_secs_f64());
        let t = Instant::now();
        std::hint::black_box(difference_u8::matrix_isa(isa, &qu[..nq * 2048], &ru, 2048));
        rate("quantised matrix ", isa, t.elapsed().as_secs_f64());
    }
}
