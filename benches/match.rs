//! `loopgan match`'s time per query frame: `cargo bench --bench match [-- N] [--million] [--pca]`.
//!
//! - **describe**: one frame at 64×32 grey through the recipe's model (base 32, F 512; random
//!   weights, which cost what trained ones do) as `fused-std` describes a query: `g_ba`'s
//!   translation, `d_a`'s encoder on it, SeqSLAM's patch normalisation of the raw frame, both
//!   standardised with a map's statistics and fused ([`Map::describe`]); also `patchnorm-std`
//!   (no network) and `gan-features-std`.
//! - **match**: [`Online::push`] on a map of N synthetic references (default 28 000) of
//!   `fused-std`'s width at that size (4096 values), whole and scanned in 256 principal
//!   directions (`--dims auto`, re-ranking 64), single frames and sequences of 10; and of
//!   `gan-features-std`'s width (512).
//! - `--million`: the projected (bfloat16) scan, the enhancement and the trajectory search of
//!   a frame over 1 000 000 references (256 values each): brute force at that size.
//! - `--pca`: the principal directions of 28 000 × 4096 at index time.
//!
//! Prints the median, mean and 95th percentile wall time per frame, the CPU time per frame,
//! the CPU, the thread count and how busy the machine was.

use loopgan::bench::machine::Reading;
use loopgan::data::Domain;
use loopgan::nn::model::{Gan, ModelConfig};
use loopgan::place::map::{self, CheckpointId, Map, Projection};
use loopgan::place::online::{self, Online, Options};
use loopgan::place::{descriptor, pca, seqslam, Descriptors};
use loopgan::Backend;
use rand::SeedableRng;
use rand_distr::Distribution;
use std::time::Instant;

fn gaussian(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rand_distr::StandardNormal.sample(&mut rng)).collect()
}

fn unit(n: usize, dim: usize, seed: u64) -> Descriptors {
    descriptor::unit_rows(&Descriptors::new(dim, gaussian(n * dim, seed)).unwrap())
}

/// Times `f` once per frame for `frames` frames after `warm` unmeasured ones; prints the line.
fn time(what: &str, frames: usize, warm: usize, mut f: impl FnMut(usize)) -> f64 {
    for t in 0..warm {
        f(t);
    }
    let (reading, cpu0) = (Reading::now(), loopgan::profile::process_cpu_seconds());
    let mut v = Vec::with_capacity(frames);
    for t in 0..frames {
        let s = Instant::now();
        f(warm + t);
        v.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = loopgan::profile::process_cpu_seconds().zip(cpu0).map(|(b, a)| (b - a) * 1e3 / frames as f64);
    let others = reading.zip(Reading::now()).and_then(|(a, b)| a.share_until(&b)).map(|s| s.others);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    println!(
        "{what:<58} {:>8.3} ms median {:>8.3} mean {:>8.3} p95 | CPU {:>7.3} ms/frame | others {:>4.0}%",
        at(0.5),
        mean,
        at(0.95),
        cpu.unwrap_or(f64::NAN),
        others.map_or(f64::NAN, |o| o * 100.0)
    );
    at(0.5)
}

/// A map of `n` synthetic unit references of `dim` values (no model), as `method` lays it out,
/// optionally scanned in `k` principal directions (a random orthonormal-ish basis: the cost is
/// the same).
fn synthetic_map(method: &str, cfg: ModelConfig, n: usize, k: Option<usize>) -> Map {
    let recipes = map::parts_of(method).unwrap();
    let parts: Vec<map::Part> = recipes
        .iter()
        .map(|&recipe| {
            let dim = map::source_width(recipe.source, &cfg);
            map::Part { recipe, dim, stats: None }
        })
        .collect();
    let dim = parts.iter().map(|p| p.dim).sum();
    let references = unit(n, dim, 1);
    let projection = k.map(|k| {
        let basis = unit(k, dim, 2);
        let projected = pca::project(&references, &basis).unwrap();
        Projection { basis, references: projected }
    });
    Map {
        method: method.into(),
        checkpoint: CheckpointId { path: "bench".into(), crc32: "0".into(), bytes: 0, step: 0 },
        config: cfg,
        names: (0..n).map(|i| format!("{i}.png")).collect(),
        reference_dir: "bench".into(),
        parts,
        references,
        projection,
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.iter().find_map(|a| a.parse().ok()).unwrap_or(28_000);
    println!(
        "loopgan match per query frame: {}; {} references",
        loopgan::bench::adapter_description(Backend::Cpu).unwrap(),
        n
    );
    let cfg = ModelConfig {
        image_channels: 1,
        image_height: 32,
        image_width: 64,
        base_channels: 32,
        feature_dim: 512,
        place_dim: 0,
        place_layer: 4,
        place_pool: false,
    };

    // describe: a map of 64 random frames gives the statistics; then one frame at a time
    let mut gan = Gan::new(cfg, 1, Backend::Cpu).unwrap();
    let frames = 64;
    let px: Vec<f32> = gaussian(frames * 2048, 5).iter().map(|v| (v * 0.5).clamp(-1.0, 1.0)).collect();
    let refs = Domain { data: px.clone(), n: frames, shape: [1, 32, 64] };
    let id = CheckpointId { path: "bench".into(), crc32: "0".into(), bytes: 0, step: 0 };
    let names: Vec<String> = (0..frames).map(|i| i.to_string()).collect();
    let mut describe_ms = 0.0;
    for method in ["fused-std", "patchnorm-std", "gan-features-std"] {
        let m = Map::build(&mut gan, id.clone(), method, &refs, names.clone(), "bench", None).unwrap();
        let ms = time(&format!("describe {method} (64x32, base 32, F 512)"), 100, 5, |t| {
            std::hint::black_box(m.describe(&mut gan, &refs.select(&[t % frames])).unwrap());
        });
        if method == "fused-std" {
            describe_ms = ms;
        }
    }

    // match: synthetic maps; the queries are noisy copies of references along the route
    let query = |m: &Map, t: usize| -> Vec<f32> {
        let r = m.references.row((1000 + t) % m.len());
        let noise = gaussian(r.len(), t as u64 + 100);
        let v: Vec<f32> = r.iter().zip(&noise).map(|(a, b)| a + 0.05 * b).collect();
        let s = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / s).collect()
    };
    let mut match_ms = Vec::new();
    for (method, k) in [("fused-std", None), ("fused-std", Some(256)), ("gan-features-std", None)] {
        let m = synthetic_map(method, cfg, n, k);
        let qs: Vec<Vec<f32>> = (0..120).map(|t| query(&m, t)).collect();
        for seq in [1, 10] {
            let mut o = Online::new(&m, Options { seq, ..Options::default() }).unwrap();
            let label = format!(
                "match {method} D {}{}, seq {seq}",
                m.references.dim,
                k.map(|k| format!(" scanned in {k} dims")).unwrap_or_default()
            );
            let ms = time(&label, 100, 20, |t| {
                std::hint::black_box(o.push(&qs[t]).unwrap());
            });
            match_ms.push((method, k, seq, ms));
        }
    }
    {
        // the parts of a projected single-frame match
        let m = synthetic_map("fused-std", cfg, n, Some(256));
        let pr = m.projection.as_ref().unwrap();
        let q = query(&m, 0);
        time("  part: the query in 256 directions (256 x 4096)", 100, 10, |_| {
            std::hint::black_box(online::dots(&q, &pr.basis).unwrap());
        });
        let pq = online::dots(&q, &pr.basis).unwrap();
        time(&format!("  part: the scan of {n} x 256, f32"), 100, 10, |_| {
            std::hint::black_box(online::distances(&pq, &pr.references).unwrap());
        });
        let b = online::Bf16Rows::new(&pr.references);
        time(&format!("  part: the scan of {n} x 256, bfloat16 (what match does)"), 100, 10, |_| {
            std::hint::black_box(b.distances(&pq).unwrap());
        });
    }
    for (method, k, seq, ms) in &match_ms {
        if *method == "fused-std" {
            println!(
                "fused-std total, describe + match (median): {:.2} ms a frame ({}, seq {seq}, {n} references)",
                describe_ms + ms,
                k.map(|k| format!("scanned in {k} dims")).unwrap_or("whole descriptors".into())
            );
        }
    }

    if args.iter().any(|a| a == "--million") {
        let big = 1_000_000;
        let rows = unit(big, 256, 7);
        let q = unit(1, 256, 8);
        let b = online::Bf16Rows::new(&rows);
        time("1 000 000 references x 256: the bfloat16 scan", 20, 3, |_| {
            std::hint::black_box(b.distances(q.row(0)).unwrap());
        });
        // what `--dims auto` keeps for such a map ([`map::auto_dims`])
        let k = map::auto_dims(big, 4096).unwrap();
        let (rows_k, q_k) = (unit(big, k, 9), unit(1, k, 10));
        let b_k = online::Bf16Rows::new(&rows_k);
        time(&format!("1 000 000 references x {k} (--dims auto): the bfloat16 scan"), 20, 3, |_| {
            std::hint::black_box(b_k.distances(q_k.row(0)).unwrap());
        });
        drop((rows_k, b_k));
        let col = b.distances(q.row(0)).unwrap();
        time("1 000 000 references: the enhancement of one column", 10, 2, |_| {
            std::hint::black_box(seqslam::enhance_column(&col, online::ENHANCE_WINDOW));
        });
        let cols: Vec<Vec<f32>> = (0..10).map(|_| seqslam::enhance_column(&col, online::ENHANCE_WINDOW)).collect();
        let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
        let p = seqslam::Params { ds: 9, k: 1, ..Default::default() };
        time("1 000 000 references: the trajectory search of 10 frames", 10, 2, |_| {
            std::hint::black_box(seqslam::search(&refs, &p));
        });
    }
    if args.iter().any(|a| a == "--pca") {
        let x = unit(n, 4096, 3);
        let t = Instant::now();
        let b = pca::principal_directions(&x, 256, 1).unwrap();
        println!("principal directions, 256 of {n} x 4096 (index time): {:.1} s", t.elapsed().as_secs_f64());
        std::hint::black_box(b);
    }
}
