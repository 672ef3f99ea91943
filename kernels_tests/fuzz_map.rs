//! A fuzz test of map files (`place::map::Map::load`): from one fixed seed, a few hundred
//! mutations of one valid map written by `Map::save` — bytes anywhere, bytes of the header's
//! metadata, the reference names, metadata keys and tensors removed (the checksum among
//! them), tensor data, shapes, rows swapped, and content edits saved with a checksum that fits
//! them. Each mutated file must be refused with a typed error naming the file, or load equal
//! to the original map (names, rows, statistics, projection, metadata); never a panic, never a
//! changed map accepted. Mutations that change what the map says must be refused.
//!
//! Each case has its own seed, printed with any finding; `LOOPGAN_FUZZ_CASE=<name prefix>`
//! runs only the cases whose name starts with it.

mod common;

use loopgan::data::{domain, synth};
use loopgan::nn::checkpoint;
use loopgan::nn::model::{Gan, ModelConfig};
use loopgan::place::map::{CheckpointId, Map};
use loopgan::Backend;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Map as JsonMap, Value};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

const SEED: u64 = 0x3a9_51c0_77e1;
/// The metadata keys of the checksum (`checkpoint::CHECKSUM_KEY`) and of earlier versions'
/// (`checkpoint::TENSOR_CHECKSUM_KEY`), spelt out so that the test runs against any version.
const CHECKSUM: &str = "crc32_all";
const OLD_CHECKSUM: &str = "crc32";
/// Mutated files tried.
const CASES: u64 = 400;

fn selected(case: &str) -> bool {
    std::env::var("LOOPGAN_FUZZ_CASE").map_or(true, |p| case.starts_with(&p))
}

fn metadata(h: &mut JsonMap<String, Value>) -> &mut JsonMap<String, Value> {
    h.get_mut("__metadata__").unwrap().as_object_mut().unwrap()
}

/// A small valid map: 12 frames of the synthetic route, `fused-std`, 4 principal directions.
fn fixture(dir: &Path) -> Map {
    let cfg = synth::SynthConfig { frames: 12, width: 64, height: 32, channels: 1, seed: 5 };
    synth::write(&cfg, dir).unwrap();
    let mc = ModelConfig {
        image_channels: 1,
        image_height: 32,
        image_width: 64,
        base_channels: 2,
        feature_dim: 4,
        place_dim: 5,
        place_layer: 3,
        place_pool: false,
    };
    let mut g = Gan::new(mc, 3, Backend::Cpu).unwrap();
    let (refs, names, _) = domain::load(&dir.join("summer"), mc.image_shape(), None, false).unwrap();
    let id = CheckpointId { path: "ck.safetensors".into(), crc32: "01234567".into(), bytes: 10, step: 2 };
    Map::build(&mut g, id, "fused-std", &refs, names, "summer", Some(4)).unwrap()
}

/// The map file at `from` with `edit` applied to its tensors and metadata, saved with a checksum that fits.
fn resaved(from: &Path, edit: impl FnOnce(&mut checkpoint::Checkpoint)) -> Vec<u8> {
    let mut ck = checkpoint::load(from).unwrap();
    edit(&mut ck);
    let list: Vec<(String, Vec<usize>, Vec<f32>)> = ck.tensors.into_iter().map(|(k, (s, v))| (k, s, v)).collect();
    let extra: Vec<(String, String)> = ck
        .metadata
        .into_iter()
        .filter(|(k, _)| !["config", "step", CHECKSUM, OLD_CHECKSUM].contains(&k.as_str()))
        .collect();
    let tmp = from.with_file_name("resaved.safetensors");
    checkpoint::save(&tmp, &list, &ck.config, ck.step, &extra).unwrap();
    std::fs::read(&tmp).unwrap()
}

/// One mutation of the map file `base` (at `good`): the bytes, what was done, and whether the
/// mutation certainly changes what the map says (then a load is a finding, equal or not).
fn mutate(rng: &mut ChaCha8Rng, base: &[u8], good: &Path, m: &Map) -> (Vec<u8>, String, bool) {
    let (h, data) = common::split_safetensors(base);
    let header_end = base.len() - data.len();
    let tensors: Vec<String> = h.keys().filter(|k| *k != "__metadata__").cloned().collect();
    let meta_keys: Vec<String> = h["__metadata__"].as_object().unwrap().keys().cloned().collect();
    let (n, dim) = (m.len(), m.references.dim);
    let refs_at = h["references"]["data_offsets"][0].as_u64().unwrap() as usize;
    let mut b = base.to_vec();
    match rng.gen_range(0..11) {
        0 => {
            // a few bytes anywhere: flipped, set, or the file cut short
            let mut what = Vec::new();
            for _ in 0..rng.gen_range(1..=3) {
                let i = rng.gen_range(0..b.len());
                match rng.gen_range(0..3) {
                    0 => {
                        let bit = rng.gen_range(0..8);
                        b[i] ^= 1 << bit;
                        what.push(format!("flip bit {bit} of byte {i}"));
                    }
                    1 => {
                        let v = *[0u8, 0xff, b'"', b'{', b'9', b' '].choose(rng).unwrap();
                        b[i] = v;
                        what.push(format!("byte {i} = {v:#04x}"));
                    }
                    _ => {
                        b.truncate(i);
                        what.push(format!("truncate to {i}"));
                    }
                }
            }
            (b, what.join(", "), false)
        }
        1 => {
            // one byte of the header (its length kept): metadata, names, shapes, offsets
            let at = rng.gen_range(8..header_end);
            let v = *b"\"{}[],:0 19-.eEax\\".choose(rng).unwrap();
            b[at] = v;
            (b, format!("header byte {at} = {:?}", v as char), false)
        }
        2 => {
            // the names, the checksum kept: two swapped, one renamed, one twice, one dropped
            let mut names = m.names.clone();
            let (i, j) = (rng.gen_range(0..n), rng.gen_range(0..n));
            let what = match rng.gen_range(0..4) {
                0 if i != j => {
                    names.swap(i, j);
                    format!("names {i} and {j} swapped")
                }
                1 => {
                    names[i].push('x');
                    format!("name {i} renamed")
                }
                2 if i != j => {
                    names[i] = names[j].clone();
                    format!("name {j} also as {i}")
                }
                _ => {
                    names.remove(i);
                    format!("name {i} dropped")
                }
            };
            let mut h = h.clone();
            metadata(&mut h).insert("names".into(), json!(serde_json::to_string(&names).unwrap()));
            (common::join_safetensors(&h, &data), what, true)
        }
        3 => {
            // a metadata entry removed (the checksum among them), or every checksum
            let mut h = h.clone();
            let what = if rng.gen_bool(0.3) {
                metadata(&mut h).remove(CHECKSUM);
                metadata(&mut h).remove(OLD_CHECKSUM);
                "every checksum removed".to_string()
            } else {
                let k = meta_keys.choose(rng).unwrap();
                metadata(&mut h).remove(k);
                format!("metadata `{k}` removed")
            };
            (common::join_safetensors(&h, &data), what, true)
        }
        4 => {
            // a tensor removed from the header (its data left), or from the file
            let t = tensors.choose(rng).unwrap().clone();
            if rng.gen_bool(0.5) {
                let mut h = h.clone();
                h.remove(&t);
                (common::join_safetensors(&h, &data), format!("tensor `{t}` removed from the header"), true)
            } else {
                let b = resaved(good, |ck| {
                    ck.tensors.remove(&t);
                });
                (b, format!("tensor `{t}` removed, the checksum recomputed"), true)
            }
        }
        5 => {
            // a byte of tensor data
            let at = rng.gen_range(header_end..b.len());
            let x = rng.gen_range(1..=255u8);
            b[at] ^= x;
            (b, format!("data byte {at} ^= {x:#04x}"), true)
        }
        6 => {
            // a tensor's shape changed, its size kept: rows and values exchanged, or flattened
            let t = tensors.choose(rng).unwrap().clone();
            let mut h = h.clone();
            let shape: Vec<u64> = h[&t]["shape"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
            let new: Vec<u64> = match shape.as_slice() {
                [a, b] if a != b => vec![*b, *a],
                [a, b] => vec![a * b],
                [a] if a % 2 == 0 => vec![2, a / 2],
                other => vec![other.iter().product::<u64>(), 1],
            };
            h.get_mut(&t).unwrap()["shape"] = json!(new);
            (common::join_safetensors(&h, &data), format!("tensor `{t}` shape {shape:?} -> {new:?}"), true)
        }
        7 => {
            // two reference rows swapped, with the checksum kept or removed
            let (i, j) = (rng.gen_range(0..n), rng.gen_range(0..n));
            let j = if i == j { (i + 1) % n } else { j };
            let row = |r: usize| header_end + refs_at + r * dim * 4;
            let (ri, rj) = (b[row(i)..row(i) + dim * 4].to_vec(), b[row(j)..row(j) + dim * 4].to_vec());
            b[row(i)..row(i) + dim * 4].copy_from_slice(&rj);
            b[row(j)..row(j) + dim * 4].copy_from_slice(&ri);
            if rng.gen_bool(0.5) {
                let (mut h, d) = common::split_safetensors(&b);
                metadata(&mut h).remove(CHECKSUM);
                (common::join_safetensors(&h, &d), format!("rows {i} and {j} swapped, the checksum removed"), true)
            } else {
                (b, format!("rows {i} and {j} swapped"), true)
            }
        }
        8 => {
            // content edits saved with a checksum that fits them
            let r = rng.gen_range(0..n);
            let k = rng.gen_range(0..4);
            let b = resaved(good, |ck| match k {
                0 => ck.tensors.get_mut("references").unwrap().1[r * dim..(r + 1) * dim].fill(0.0),
                1 => ck.tensors.get_mut("references").unwrap().1[r * dim..(r + 1) * dim]
                    .iter_mut()
                    .for_each(|v| *v *= 1.5),
                2 => {
                    let s = &mut ck.tensors.get_mut("stats.0.scale").unwrap().1;
                    let at = r % s.len();
                    s[at] = -s[at].abs() - 0.1;
                }
                _ => {
                    let p = &mut ck.tensors.get_mut("projection").unwrap().1;
                    p.iter_mut().enumerate().for_each(|(i, v)| *v = ((i * 7919 + r) % 13) as f32 / 13.0 - 0.5);
                }
            });
            let what = ["a zero row", "a row of length 1.5", "a negative scale", "an arbitrary projection"][k];
            (b, format!("{what} (row {r}), the checksum recomputed"), true)
        }
        9 => {
            // a name twice, or one name fewer, with a checksum that fits
            let (i, j) = (rng.gen_range(0..n), rng.gen_range(0..n));
            let j = if i == j { (i + 1) % n } else { j };
            let mut names = m.names.clone();
            let what = if rng.gen_bool(0.5) {
                names[i] = names[j].clone();
                format!("name {j} also as {i}, the checksum recomputed")
            } else {
                names.remove(i);
                format!("name {i} dropped, the checksum recomputed")
            };
            let b = resaved(good, |ck| {
                ck.metadata.insert("names".into(), serde_json::to_string(&names).unwrap());
            });
            (b, what, true)
        }
        _ => {
            // the same content in another header layout (keys reordered, other padding): loads equal
            let (h, data) = common::split_safetensors(base);
            let mut entries: Vec<(String, Value)> = h.into_iter().collect();
            entries.shuffle(rng);
            let mut text = String::from("{");
            for (i, (k, v)) in entries.iter().enumerate() {
                if i > 0 {
                    text.push_str(", ");
                }
                text.push_str(&format!("{}: {}", json!(k), v));
            }
            text.push('}');
            let mut hb = text.into_bytes();
            hb.resize(hb.len().next_multiple_of(8) + 8 * rng.gen_range(0..3), b' ');
            let mut out = (hb.len() as u64).to_le_bytes().to_vec();
            out.extend(hb);
            out.extend(data);
            (out, "the header's keys reordered and padded".to_string(), false)
        }
    }
}

#[test]
fn mutated_maps_are_refused_or_load_unchanged() {
    let tmp = tempfile::tempdir().unwrap();
    let m = fixture(&tmp.path().join("route"));
    let good = tmp.path().join("good.safetensors");
    m.save(&good).unwrap();
    let base = std::fs::read(&good).unwrap();
    let original = Map::load(&good).unwrap();
    assert_eq!(original, m);
    let path = tmp.path().join("mutated.safetensors");
    let (mut panics, mut wrong) = (Vec::new(), Vec::new());
    let (mut run, mut loaded, mut refused, mut changed_refused) = (0, 0, 0, 0);
    for i in 0..CASES {
        let seed = SEED.wrapping_add(i);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (b, what, changes) = mutate(&mut rng, &base, &good, &m);
        let name = format!("map #{i} (seed {seed:#x}): {what}");
        if !selected(&name) {
            continue;
        }
        std::fs::write(&path, &b).unwrap();
        run += 1;
        let r = match catch_unwind(AssertUnwindSafe(|| Map::load(&path))) {
            Ok(r) => r,
            Err(p) => {
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                panics.push(format!("{name}: panicked: {msg}"));
                continue;
            }
        };
        match r {
            Ok(got) => {
                loaded += 1;
                if b == base {
                    continue;
                }
                if changes {
                    wrong.push(format!(
                        "{name}: a changed map was accepted (equal to the original: {})",
                        got == original
                    ));
                } else if got != original {
                    wrong.push(format!("{name}: loaded a map that differs from the original"));
                }
            }
            Err(e) => {
                refused += 1;
                changed_refused += changes as usize;
                let msg = e.to_string();
                if !msg.contains("mutated.safetensors") {
                    wrong.push(format!("{name}: the error does not name the file: {msg}"));
                }
            }
        }
    }
    eprintln!(
        "{run} mutated maps: {loaded} loaded unchanged, {refused} refused ({changed_refused} that changed the map)"
    );
    assert!(panics.is_empty(), "{} panics:\n{}", panics.len(), panics.join("\n"));
    assert!(wrong.is_empty(), "{} wrong outcomes:\n{}", wrong.len(), wrong.join("\n"));
    if std::env::var("LOOPGAN_FUZZ_CASE").is_err() {
        assert_eq!(run as u64, CASES, "every case ran");
        assert!(loaded > 0 && refused > 0 && changed_refused > 0, "{loaded} loaded, {refused} refused");
    }
}
