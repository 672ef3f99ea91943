//! A fuzz test of our own: from one fixed seed, a few hundred mutated inputs to the
//! loaders: PNG and JPEG frames (`data::load_folder`, `data::probe`), checkpoints
//! (`nn::checkpoint::load`) and golden cases (`audit::golden::load` + `audit::check_golden`).
//! Each must load or give a typed `loopgan::Error`, never panic. A mutated checkpoint that
//! loads must hold exactly what the original holds (tensors, shapes, config, step and
//! metadata); one whose tensor data changed, or that lost its `crc32` key, must be refused.
//! A golden case whose expected tensors, or a parameter that fixes its shapes or values,
//! changed must not pass the audit, and one whose expected values were left equal must
//! still pass. Each family asserts how many cases it ran and that both outcomes occurred.
//!
//! Every case has its own seed, derived from [`SEED`] and printed with any finding, so a
//! failure can be replayed: `LOOPGAN_FUZZ_CASE=<name prefix>` runs only the cases whose
//! name starts with it.

mod common;

use loopgan::audit::compare::widen;
use loopgan::audit::{check_golden, compare, golden, Tol};
use loopgan::data::{load_folder, probe, Channels, FrameRange, LoadOptions};
use loopgan::nn::checkpoint;
use loopgan::Backend;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::Dtype;
use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

const SEED: u64 = 0x100b_6a4e_f022;

/// The cases of each family.
const PNG_CASES: u64 = 400;
const JPEG_CASES: u64 = 300;
const CHECKPOINT_CASES: u64 = 500;
const GOLDEN_CASES: u64 = 800;

/// What went wrong, case by case.
#[derive(Default)]
struct Findings {
    panics: Vec<String>,
    wrong: Vec<String>,
    /// Cases selected, calls run, calls that loaded (Ok), calls refused with a typed error.
    cases: usize,
    run: usize,
    ok: usize,
    refused: usize,
    /// Checks made beyond "no panic", by kind (e.g. loads compared with the original), so
    /// a family can assert that each kind of check was reached.
    checked: std::collections::BTreeMap<&'static str, usize>,
}

impl Findings {
    /// Runs `f`, recording a panic under `case`.
    fn guard<T>(&mut self, case: &str, f: impl FnOnce() -> T) -> Option<T> {
        match catch_unwind(AssertUnwindSafe(f)) {
            Ok(v) => Some(v),
            Err(p) => {
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "(no message)".into());
                self.panics.push(format!("{case}: panicked: {msg}"));
                None
            }
        }
    }

    fn check(&mut self, kind: &'static str) {
        *self.checked.entry(kind).or_default() += 1;
    }

    fn count<T>(&mut self, r: &loopgan::Result<T>) {
        self.run += 1;
        if r.is_ok() {
            self.ok += 1;
        } else {
            self.refused += 1;
        }
    }
}

fn filter() -> Option<String> {
    std::env::var("LOOPGAN_FUZZ_CASE").ok()
}

fn selected(case: &str) -> bool {
    filter().is_none_or(|p| case.starts_with(&p))
}

/// The seed of case `i` of family `family`.
fn case_seed(family: u64, i: u64) -> u64 {
    SEED.wrapping_add(family << 40).wrapping_add(i)
}

/// One to three byte-level mutations (flip, set, truncate, insert, delete, copy) of `b`
/// at or after byte `lo`; returns what was done.
fn mutate_bytes(rng: &mut ChaCha8Rng, b: &mut Vec<u8>, lo: usize) -> String {
    let mut what = Vec::new();
    for _ in 0..rng.gen_range(1..=3) {
        if b.len() <= lo {
            b.push(rng.gen());
            what.push("append a byte".to_string());
            continue;
        }
        let i = rng.gen_range(lo..b.len());
        match rng.gen_range(0..8) {
            0 | 1 => {
                let bit = rng.gen_range(0..8);
                b[i] ^= 1 << bit;
                what.push(format!("flip bit {bit} of byte {i}"));
            }
            2 => {
                let v = *[0u8, 0xff, 0x7f, 0x80, 1, b'"', b'{', b'9'].choose(rng).unwrap();
                b[i] = v;
                what.push(format!("byte {i} = {v:#04x}"));
            }
            3 => {
                b.truncate(i);
                what.push(format!("truncate to {i} bytes"));
            }
            4 => {
                let n = rng.gen_range(1..=16);
                let ins: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
                b.splice(i..i, ins);
                what.push(format!("insert {n} random bytes at {i}"));
            }
            5 => {
                let n = rng.gen_range(1..=16).min(b.len() - i);
                b.drain(i..i + n);
                what.push(format!("delete {n} bytes at {i}"));
            }
            6 => {
                let n = rng.gen_range(1..=32).min(b.len() - i);
                let chunk = b[i..i + n].to_vec();
                let j = rng.gen_range(lo..=b.len());
                b.splice(j..j, chunk);
                what.push(format!("copy {n} bytes from {i} to {j}"));
            }
            _ => {
                let n = rng.gen_range(1..=8).min(b.len() - i);
                b[i..i + n].iter_mut().for_each(|x| *x = 0xff);
                what.push(format!("{n} bytes of 0xff at {i}"));
            }
        }
    }
    what.join(", ")
}

// ---------------------------------------------------------------------------------------
// images

fn encode(img: &image::DynamicImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// Small valid images: grey, RGB, RGBA and 16-bit PNGs; grey and RGB JPEGs.
fn seed_images() -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let (w, h) = (9u32, 6u32);
    let px = |x: u32, y: u32, c: u32| ((x * 37 + y * 91 + c * 53) % 256) as u8;
    let grey = image::GrayImage::from_fn(w, h, |x, y| image::Luma([px(x, y, 0)]));
    let rgb = image::RgbImage::from_fn(w, h, |x, y| image::Rgb([px(x, y, 0), px(x, y, 1), px(x, y, 2)]));
    let rgba = image::RgbaImage::from_fn(w, h, |x, y| image::Rgba([px(x, y, 0), px(x, y, 1), px(x, y, 2), 200]));
    let grey16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        image::Luma([px(x, y, 0) as u16 * 257 + 3])
    });
    let big = image::RgbImage::from_fn(16, 12, |x, y| image::Rgb([px(x, y, 0), px(x, y, 1), px(x, y, 2)]));
    let png = image::ImageFormat::Png;
    let jpeg = image::ImageFormat::Jpeg;
    let pngs = vec![
        encode(&grey.clone().into(), png),
        encode(&rgb.into(), png),
        encode(&rgba.into(), png),
        encode(&grey16.into(), png),
    ];
    let jpegs = vec![encode(&big.into(), jpeg), encode(&grey.into(), jpeg)];
    (pngs, jpegs)
}

/// Recomputes the CRC of every PNG chunk whose length fits the file, so a mutation reaches
/// past the CRC check into the decoder.
fn fix_png_crcs(b: &mut [u8]) {
    let mut pos = 8;
    while pos + 12 <= b.len() {
        let len = u32::from_be_bytes([b[pos], b[pos + 1], b[pos + 2], b[pos + 3]]) as usize;
        if len > b.len() || pos + 12 + len > b.len() {
            break;
        }
        let crc = crc32fast::hash(&b[pos + 4..pos + 8 + len]);
        b[pos + 8 + len..pos + 12 + len].copy_from_slice(&crc.to_be_bytes());
        pos += 12 + len;
    }
}

/// A PNG mutation: bytes, or an IHDR field (width, height, bit depth, colour type,
/// interlace) with its CRC fixed, then optionally every CRC fixed.
fn mutate_png(rng: &mut ChaCha8Rng, b: &mut Vec<u8>) -> String {
    let mut what = if rng.gen_bool(0.35) && b.len() >= 33 {
        // IHDR data is bytes 16..29: width, height (u32 BE), depth, colour, compression, filter, interlace
        match rng.gen_range(0..4) {
            0 | 1 => {
                let at = if rng.gen_bool(0.5) { 16 } else { 20 };
                let v =
                    *[0u32, 1, 2, 3, 65_535, 65_536, 1 << 20, 0x7fff_ffff, 0x8000_0000, u32::MAX].choose(rng).unwrap();
                b[at..at + 4].copy_from_slice(&v.to_be_bytes());
                format!("IHDR {} = {v}", if at == 16 { "width" } else { "height" })
            }
            2 => {
                let (at, v) = if rng.gen_bool(0.5) {
                    (24, *[0u8, 1, 2, 3, 4, 5, 8, 16, 32, 255].choose(rng).unwrap())
                } else {
                    (25, *[0u8, 1, 2, 3, 4, 5, 6, 7, 255].choose(rng).unwrap())
                };
                b[at] = v;
                format!("IHDR {} = {v}", if at == 24 { "bit depth" } else { "colour type" })
            }
            _ => {
                let at = rng.gen_range(26..29);
                let v = rng.gen_range(0..4u8);
                b[at] = v;
                format!("IHDR byte {at} = {v}")
            }
        }
    } else {
        mutate_bytes(rng, b, 0)
    };
    if b.len() >= 33 && (what.starts_with("IHDR") || rng.gen_bool(0.5)) {
        fix_png_crcs(b);
        what += ", CRCs fixed";
    }
    what
}

/// A JPEG mutation: bytes, or the SOF frame's height or width.
fn mutate_jpeg(rng: &mut ChaCha8Rng, b: &mut Vec<u8>) -> String {
    let sof = b.windows(2).position(|w| w[0] == 0xff && (w[1] == 0xc0 || w[1] == 0xc2));
    match sof {
        // FF C0, length (2), precision (1), height (2), width (2)
        Some(at) if rng.gen_bool(0.3) && at + 9 <= b.len() => {
            let field = if rng.gen_bool(0.5) { at + 5 } else { at + 7 };
            let v = *[0u16, 1, 17, 300, 0xffff].choose(rng).unwrap();
            b[field..field + 2].copy_from_slice(&v.to_be_bytes());
            format!("SOF {} = {v}", if field == at + 5 { "height" } else { "width" })
        }
        _ => mutate_bytes(rng, b, 0),
    }
}

fn image_case(f: &mut Findings, dir: &Path, ext: &str, name: &str, bytes: &[u8], rng: &mut ChaCha8Rng) {
    // a fresh folder: the mutated frame, and sometimes a valid frame before it
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(format!("frame.{ext}")), bytes).unwrap();
    let companion = rng.gen_bool(0.3);
    if companion {
        let good = image::GrayImage::from_fn(9, 6, |x, y| image::Luma([(x * 20 + y) as u8]));
        good.save(dir.join("a0.png")).unwrap();
    }
    let opts = LoadOptions {
        channels: if rng.gen_bool(0.5) { Channels::Grey } else { Channels::Rgb },
        size: *[None, Some((5, 4)), Some((1, 1)), Some((12, 7))].choose(rng).unwrap(),
        frames: None,
        skip_bad: rng.gen_bool(0.4),
    };
    let case = format!("{name}, {opts:?}");
    if let Some(r) = f.guard(&case, || load_folder(dir, &opts)) {
        f.count(&r);
        if let Ok(set) = &r {
            let (c, n) = (opts.channels.count(), set.len());
            if set.data.len() != n * set.frame_len()
                || set.channels != c
                || n + set.skipped.len() != 1 + companion as usize
            {
                f.wrong.push(format!(
                    "{case}: inconsistent set: {n} frames of {}x{}x{} with {} values",
                    set.channels,
                    set.height,
                    set.width,
                    set.data.len()
                ));
            }
            if let Some((w, h)) = opts.size {
                if (set.width, set.height) != (w as usize, h as usize) {
                    f.wrong.push(format!("{case}: frames are {}x{}, not the size asked for", set.width, set.height));
                }
            }
        }
    }
    let frames = if rng.gen_bool(0.5) { None } else { Some(FrameRange { first: 1, last: 1 + companion as usize }) };
    let skip = rng.gen_bool(0.5);
    if let Some(r) = f.guard(&format!("{name}, probe {frames:?} skip_bad {skip}"), || probe(dir, frames, skip)) {
        f.count(&r);
    }
}

#[test]
fn mutated_images_load_or_fail_cleanly() {
    let (pngs, jpegs) = seed_images();
    let tmp = tempfile::tempdir().unwrap();
    let mut f = Findings::default();
    for (family, ext, seeds, cases) in [(1u64, "png", &pngs, PNG_CASES), (2, "jpg", &jpegs, JPEG_CASES)] {
        // the unmutated images load
        for (k, s) in seeds.iter().enumerate() {
            let dir = tmp.path().join(format!("{ext}-seed{k}"));
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(format!("f.{ext}")), s).unwrap();
            let set = load_folder(&dir, &LoadOptions::default()).unwrap();
            assert_eq!(set.len(), 1);
        }
        for i in 0..cases {
            let seed = case_seed(family, i);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let k = rng.gen_range(0..seeds.len());
            let mut b = seeds[k].clone();
            let what = if ext == "png" { mutate_png(&mut rng, &mut b) } else { mutate_jpeg(&mut rng, &mut b) };
            let name = format!("{ext} #{i} (seed {seed:#x}, image {k}): {what}");
            if selected(&name) {
                f.cases += 1;
                image_case(&mut f, &tmp.path().join(ext), ext, &name, &b, &mut rng);
            }
        }
    }
    report(&f, "images", (PNG_CASES + JPEG_CASES) as usize, 2, &[]);
}

// ---------------------------------------------------------------------------------------
// checkpoints

/// A structural mutation of a safetensors header: a tensor's dtype, shape or offsets, a
/// tensor removed or aliased, metadata values changed or made non-strings.
fn mutate_header(rng: &mut ChaCha8Rng, b: &[u8], meta_keys: &[&str]) -> (Vec<u8>, String) {
    use serde_json::{json, Value};
    let (mut h, data) = common::split_safetensors(b);
    let names: Vec<String> = h.keys().filter(|k| *k != "__metadata__").cloned().collect();
    let t = names.choose(rng).unwrap().clone();
    let what = match rng.gen_range(0..7) {
        0 => {
            let d = *["F16", "BF16", "F64", "I32", "U8", "BOOL", "F8_E4M3", "bogus", ""].choose(rng).unwrap();
            h[&t]["dtype"] = json!(d);
            format!("`{t}` dtype {d:?}")
        }
        1 => {
            let old: Vec<u64> = serde_json::from_value(h[&t]["shape"].clone()).unwrap();
            let mut rev = old.clone();
            rev.reverse();
            let mut plus = old.clone();
            if let Some(d) = plus.last_mut() {
                *d += 1;
            }
            let s: Value = match rng.gen_range(0..8) {
                0 => json!([]),
                1 => json!([0]),
                2 => json!([u64::MAX]),
                3 => json!([1u64 << 32, 1u64 << 32]),
                4 => json!([1, 1, 1, 1, 1, 1, 1, 1, 1]),
                5 => json!(rev),
                6 => json!([-1]),
                _ => json!(plus),
            };
            let w = format!("`{t}` shape {s}");
            h[&t]["shape"] = s;
            w
        }
        2 => {
            let [a, e]: [u64; 2] = serde_json::from_value(h[&t]["data_offsets"].clone()).unwrap();
            let len = data.len() as u64;
            let o = *[
                [e, a],
                [a, len + 4],
                [a + 1, e + 1],
                [0, len],
                [a, a],
                [u64::MAX - 1, u64::MAX],
                [a, e.saturating_sub(1)],
            ]
            .choose(rng)
            .unwrap();
            h[&t]["data_offsets"] = json!(o);
            format!("`{t}` data_offsets {o:?}")
        }
        3 => {
            h.remove(&t);
            format!("`{t}` removed")
        }
        4 => {
            let v = h[&t].clone();
            h.insert(format!("{t}.alias"), v);
            format!("`{t}` aliased")
        }
        5 => {
            let k = *meta_keys.choose(rng).unwrap();
            let v = *["-1", "1e99", "", "abc", "18446744073709551616", "{", "null", "[]", "0", "00000000", "nan"]
                .choose(rng)
                .unwrap();
            h.entry("__metadata__").or_insert_with(|| json!({}))[k] = json!(v);
            format!("metadata `{k}` = {v:?}")
        }
        _ => {
            let k = *meta_keys.choose(rng).unwrap();
            let v = [json!(7), json!(null), json!(["x"]), json!({"a": "b"})].choose(rng).unwrap().clone();
            let w = format!("metadata `{k}` = {v} (not a string)");
            h.entry("__metadata__").or_insert_with(|| json!({}))[k] = v;
            w
        }
    };
    (common::join_safetensors(&h, &data), what)
}

#[test]
fn mutated_checkpoints_load_or_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("good.safetensors");
    let vals = |n: usize, s: f32| (0..n).map(|i| (i as f32 * 0.37 + s).sin()).collect::<Vec<f32>>();
    let tensors = vec![
        ("g_ab.enc1.conv.weight".to_string(), vec![3, 2, 2, 2], vals(24, 0.1)),
        ("d_a.fc1.bias".to_string(), vec![5], vals(5, 0.2)),
        ("opt.step".to_string(), vec![], vec![3.0]),
        ("bn.running_mean".to_string(), vec![0], vec![]),
    ];
    let config = serde_json::json!({"base_channels": 2, "feature_dim": 4, "size": [32, 64]});
    checkpoint::save(&good, &tensors, &config, 7, &[("domain_a".into(), "summer".into())]).unwrap();
    let base = std::fs::read(&good).unwrap();
    let original = checkpoint::load(&good).unwrap();
    let header_end = 8 + u64::from_le_bytes(base[..8].try_into().unwrap()) as usize;
    let meta_keys = ["config", "step", CHECKSUM_KEYS[0], CHECKSUM_KEYS[1], "domain_a"];
    let path = tmp.path().join("mutated.safetensors");
    let mut f = Findings::default();
    for i in 0..CHECKPOINT_CASES {
        let seed = case_seed(3, i);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut b = base.clone();
        // `must_refuse`: the tensor bytes changed and nothing else, so the checksum must catch
        // them, or the checksum key itself is gone
        let (what, must_refuse) = match rng.gen_range(0..7) {
            0 => (mutate_bytes(&mut rng, &mut b, 0), false),
            1 => {
                let v = *[
                    0u64,
                    1,
                    7,
                    8,
                    (header_end - 9) as u64,
                    (header_end - 7) as u64,
                    b.len() as u64,
                    u64::MAX,
                    1 << 40,
                ]
                .choose(&mut rng)
                .unwrap();
                b[..8].copy_from_slice(&v.to_le_bytes());
                (format!("header length = {v}"), false)
            }
            2 => {
                // header bytes only, its length kept
                let at = rng.gen_range(8..header_end);
                let v = *b"\"{}[],:0 9-.eE\\x".choose(&mut rng).unwrap();
                b[at] = v;
                (format!("header byte {at} = {:?}", v as char), false)
            }
            3 | 4 => {
                let (m, w) = mutate_header(&mut rng, &base, &meta_keys);
                b = m;
                (w, false)
            }
            5 => {
                let at = rng.gen_range(header_end..b.len());
                let x = rng.gen_range(1..=255u8);
                b[at] ^= x;
                (format!("data byte {at} ^= {x:#04x}"), true)
            }
            _ => {
                let (m, w, crc_gone) = remove_metadata_key(&mut rng, &base, &meta_keys);
                b = m;
                (w, crc_gone)
            }
        };
        let name = format!("checkpoint #{i} (seed {seed:#x}): {what}");
        if !selected(&name) {
            continue;
        }
        std::fs::write(&path, &b).unwrap();
        f.cases += 1;
        if what.starts_with("every checksum key") {
            f.check("checksum key removed");
        }
        let Some(r) = f.guard(&name, || checkpoint::load(&path)) else { continue };
        f.count(&r);
        match &r {
            Ok(c) => {
                for (t, (shape, v)) in &c.tensors {
                    if v.len() != shape.iter().product::<usize>() || v.iter().any(|x| !x.is_finite()) {
                        f.wrong.push(format!("{name}: loaded `{t}` with {} values for shape {shape:?}", v.len()));
                    }
                }
                // a changed byte is a burst error of at most 8 bits, which CRC-32 always detects
                if must_refuse {
                    let same = same_content(c, &original).is_none();
                    f.wrong.push(format!("{name}: loaded, but it must be refused (content equal: {same})"));
                }
                // a file that loads must hold what was saved, whatever bytes around it changed
                f.check("loads compared with the original");
                if let Some(diff) = same_content(c, &original) {
                    f.wrong.push(format!("{name}: loaded with other content than the original: {diff}"));
                }
            }
            Err(e) => {
                let msg = e.to_string();
                if !msg.contains("mutated.safetensors") {
                    f.wrong.push(format!("{name}: the error does not name the file: {msg}"));
                }
            }
        }
    }
    report(
        &f,
        "checkpoints",
        CHECKPOINT_CASES as usize,
        1,
        &["loads compared with the original", "checksum key removed"],
    );
}

/// The metadata keys of a checkpoint's checksum (`checkpoint::CHECKSUM_KEY`, over metadata
/// and tensors) and of earlier versions' (`checkpoint::TENSOR_CHECKSUM_KEY`, over tensors),
/// spelt out so that the test runs against either version.
const CHECKSUM_KEYS: [&str; 2] = ["crc32_all", "crc32"];

/// Every checksum key removed from the header (half the time) or another metadata key,
/// sometimes with a tensor data byte or a metadata value changed as well; true when the file
/// is left without a checksum.
fn remove_metadata_key(rng: &mut ChaCha8Rng, b: &[u8], meta_keys: &[&str]) -> (Vec<u8>, String, bool) {
    let (mut h, mut data) = common::split_safetensors(b);
    let meta = h.get_mut("__metadata__").and_then(|m| m.as_object_mut()).expect("the checkpoint has metadata");
    let mut what = if rng.gen_bool(0.5) {
        for k in CHECKSUM_KEYS {
            meta.remove(k);
        }
        format!("every checksum key {CHECKSUM_KEYS:?} removed")
    } else {
        let k = *meta_keys.iter().filter(|k| !CHECKSUM_KEYS.contains(k)).collect::<Vec<_>>().choose(rng).unwrap();
        meta.remove(*k);
        format!("metadata `{k}` removed")
    };
    match rng.gen_range(0..3) {
        0 if !data.is_empty() => {
            let at = rng.gen_range(0..data.len());
            data[at] ^= 0x10;
            what += &format!(", data byte {at} ^= 0x10");
        }
        1 => {
            let other = *meta_keys
                .iter()
                .filter(|k| meta.contains_key(**k) && !CHECKSUM_KEYS.contains(k))
                .collect::<Vec<_>>()
                .choose(rng)
                .unwrap();
            meta.insert(other.to_string(), serde_json::json!("1"));
            what += &format!(", metadata `{other}` = \"1\"");
        }
        _ => {}
    }
    let unchecked = CHECKSUM_KEYS.iter().all(|k| !meta.contains_key(*k));
    (common::join_safetensors(&h, &data), what, unchecked)
}

/// Where a loaded checkpoint differs from `original` (tensor names, shapes, value bits,
/// config, step or metadata), or `None` when it holds the same.
fn same_content(c: &checkpoint::Checkpoint, original: &checkpoint::Checkpoint) -> Option<String> {
    let names = |c: &checkpoint::Checkpoint| c.tensors.keys().cloned().collect::<Vec<_>>();
    if names(c) != names(original) {
        return Some(format!("tensors {:?}, the original's {:?}", names(c), names(original)));
    }
    for (t, (shape, v)) in &original.tensors {
        let (s, w) = &c.tensors[t];
        if s != shape {
            return Some(format!("`{t}` has shape {s:?}, the original {shape:?}"));
        }
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        if bits(w) != bits(v) {
            let i = (0..v.len().min(w.len())).find(|&i| v[i].to_bits() != w[i].to_bits()).unwrap_or(v.len());
            return Some(format!("`{t}` differs at [{i}]"));
        }
    }
    if c.config != original.config {
        return Some(format!("config {}, the original {}", c.config, original.config));
    }
    if c.step != original.step {
        return Some(format!("step {}, the original {}", c.step, original.step));
    }
    if c.metadata != original.metadata {
        let mut keys: Vec<&String> = c.metadata.keys().chain(original.metadata.keys()).collect();
        keys.sort();
        keys.dedup();
        let differ: Vec<&&String> = keys.iter().filter(|k| c.metadata.get(**k) != original.metadata.get(**k)).collect();
        return Some(format!("metadata {differ:?} differ"));
    }
    None
}

// ---------------------------------------------------------------------------------------
// golden cases

#[derive(Clone)]
struct StTensor {
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl StTensor {
    fn values(&self) -> Vec<f32> {
        self.bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
    }
    fn set_values(&mut self, v: &[f32]) {
        self.bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    }
}

#[derive(Clone)]
struct StFile {
    meta: HashMap<String, String>,
    tensors: Vec<StTensor>,
}

impl StFile {
    fn read(path: &Path) -> StFile {
        let bytes = std::fs::read(path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let mut tensors: Vec<StTensor> = st
            .tensors()
            .into_iter()
            .map(|(name, v)| StTensor { name, dtype: v.dtype(), shape: v.shape().to_vec(), bytes: v.data().to_vec() })
            .collect();
        tensors.sort_by(|a, b| a.name.cmp(&b.name));
        StFile { meta: header.metadata().clone().unwrap_or_default(), tensors }
    }

    fn to_bytes(&self) -> Vec<u8> {
        let views: Vec<(String, safetensors::tensor::TensorView)> = self
            .tensors
            .iter()
            .map(|t| {
                (t.name.clone(), safetensors::tensor::TensorView::new(t.dtype, t.shape.clone(), &t.bytes).unwrap())
            })
            .collect();
        safetensors::serialize(views, &Some(self.meta.clone())).unwrap()
    }

    fn get(&mut self, name: &str) -> Option<&mut StTensor> {
        self.tensors.iter_mut().find(|t| t.name == name)
    }
}

/// What a mutated golden case may do in the audit.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// Load, or be refused; no wrong pass asked about (e.g. a changed input bit).
    Any,
    /// Must not pass: refused when loading, or at least one row fails.
    NoPass,
    /// The expected values were left equal: must load and pass.
    Pass,
}

const EXPECTED: [&str; 6] = ["y", "grad_x", "grad_weight", "grad_bias", "new_running_mean", "new_running_var"];
const INPUTS: [&str; 6] = ["x", "weight", "bias", "running_mean", "running_var", "grad_y"];
const PARAMS: [&str; 9] =
    ["stride", "padding", "output_padding", "dilation", "groups", "eps", "momentum", "negative_slope", "training"];
const VALUES: [&str; 22] = [
    "0",
    "-1",
    "1e99",
    "nan",
    "inf",
    "-inf",
    "1.5",
    "abc",
    "",
    "65536",
    "65537",
    "3",
    "2",
    "1",
    "true",
    "false",
    " 2 ",
    "1e-300",
    "18446744073709551616",
    "0x10",
    "2.0",
    "-0",
];

fn numel(s: &[usize]) -> usize {
    s.iter().product()
}

/// Another shape with the same number of values as `s` (flattened, reversed or split).
fn reshaped(rng: &mut ChaCha8Rng, s: &[usize]) -> Vec<usize> {
    let n = numel(s);
    let mut rev = s.to_vec();
    rev.reverse();
    let options =
        [vec![n], rev, [&[1usize][..], s].concat(), vec![n / 2, 2], s.iter().copied().filter(|&d| d != 1).collect()];
    let valid: Vec<&Vec<usize>> = options.iter().filter(|o| numel(o) == n && o.as_slice() != s).collect();
    valid.choose(rng).map(|v| (*v).clone()).unwrap_or_else(|| vec![n, 1])
}

/// What changing expected values `old` to `new` allows: equal values must pass; a change
/// far over any tolerance (rtol ≤ 1e-3), or a value that is not finite, must not; one in
/// between may go either way. (Over `1e-4 + 1e-2·max |old|` is over the audit's bound from
/// `max |new|` too: were `max |new|` twice `max |old|` or more, the change would be half of it.)
fn verdict(old: &[f32], new: &[f32]) -> Expect {
    let c = compare(&widen(new), &widen(old), Tol::new(1e-4, 1e-2));
    if !c.pass {
        Expect::NoPass
    } else if c.max_abs_err == 0.0 {
        Expect::Pass
    } else {
        Expect::Any
    }
}

/// One mutation of a golden case and what the audit may then do.
fn mutate_golden(rng: &mut ChaCha8Rng, file: &mut StFile) -> (String, Expect) {
    let names: Vec<String> = file.tensors.iter().map(|t| t.name.clone()).collect();
    let expected: Vec<String> = names.iter().filter(|n| EXPECTED.contains(&n.as_str())).cloned().collect();
    let inputs: Vec<String> = names.iter().filter(|n| INPUTS.contains(&n.as_str())).cloned().collect();
    let op = file.meta.get("op").cloned().unwrap_or_default();
    match rng.gen_range(0..10) {
        0 | 1 => {
            // a parameter's value
            let key = *PARAMS.choose(rng).unwrap();
            let v = *VALUES.choose(rng).unwrap();
            let old = file.meta.insert(key.to_string(), v.to_string());
            let parse = |s: &str| s.trim().parse::<f64>().ok();
            let default = match key {
                "stride" | "dilation" | "groups" => Some(1.0),
                "padding" | "output_padding" => Some(0.0),
                "negative_slope" => Some(0.01),
                "momentum" => Some(0.1),
                _ => None,
            };
            let old_num = old.as_deref().and_then(parse).or(default);
            // a parameter that fixes the output's shape, changed to another whole number
            let shapes_change = op.starts_with("conv")
                && ["stride", "padding", "output_padding"].contains(&key)
                && (key != "output_padding" || op == "conv_transpose2d")
                && parse(v).is_some_and(|x| x.fract() == 0.0 && Some(x) != old_num);
            let bool_of = |s: &str| match s.trim().to_lowercase().as_str() {
                "true" | "1" => Some(true),
                "false" | "0" => Some(false),
                _ => None,
            };
            let training_flips = op == "batch_norm2d"
                && key == "training"
                && bool_of(v).is_some_and(|b| Some(b) != old.as_deref().map_or(Some(true), bool_of));
            // a parameter the op's values depend on, changed to another number (or to what
            // is no number, which must be refused)
            let values_change = match key {
                "negative_slope" => op == "leaky_relu",
                // running statistics move by the momentum in training mode alone
                "momentum" => {
                    op == "batch_norm2d" && file.meta.get("training").map_or(Some(true), |s| bool_of(s)) == Some(true)
                }
                _ => false,
            } && parse(v).map(|x| x as f32) != old_num.map(|x| x as f32);
            let expect = if shapes_change || training_flips || values_change { Expect::NoPass } else { Expect::Any };
            (format!("metadata `{key}` = {v:?} (was {old:?})"), expect)
        }
        2 => {
            let v = *[
                "conv2d",
                "conv_transpose2d",
                "batch_norm2d",
                "leaky_relu",
                "linear",
                "conv3d",
                "",
                "CONV2D",
                " linear",
            ]
            .choose(rng)
            .unwrap();
            let old = file.meta.insert("op".into(), v.into());
            let expect = if old.as_deref() == Some(v) { Expect::Pass } else { Expect::NoPass };
            (format!("metadata `op` = {v:?} (was {old:?})"), expect)
        }
        3 | 4 => {
            // one expected tensor's values
            let t = expected.choose(rng).unwrap().clone();
            let tensor = file.get(&t).unwrap();
            let mut v = tensor.values();
            let i = rng.gen_range(0..v.len());
            let max = v.iter().fold(0f32, |m, x| m.max(x.abs()));
            let (what, expect) = match rng.gen_range(0..6) {
                0 => {
                    let d = 0.1 * (max + 1.0) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
                    v[i] += d;
                    (format!("`{t}`[{i}] += {d}"), Expect::NoPass)
                }
                1 => {
                    let bad = *[f32::NAN, f32::INFINITY, f32::NEG_INFINITY].choose(rng).unwrap();
                    v[i] = bad;
                    (format!("`{t}`[{i}] = {bad}"), Expect::NoPass)
                }
                2 => {
                    v.iter_mut().for_each(|x| *x += 1e6);
                    v[i] = f32::INFINITY;
                    (format!("`{t}` += 1e6 and [{i}] = inf"), Expect::NoPass)
                }
                3 => {
                    // the same value (a zero's sign flipped: values compare equal)
                    if v[i] == 0.0 {
                        v[i] = -v[i];
                    }
                    (format!("`{t}`[{i}] left equal"), Expect::Pass)
                }
                4 => {
                    let old = v.clone();
                    v.iter_mut().for_each(|x| *x *= 2.0);
                    (format!("`{t}` doubled"), verdict(&old, &v))
                }
                _ => {
                    let old = v.clone();
                    v.reverse();
                    (format!("`{t}` reversed"), verdict(&old, &v))
                }
            };
            tensor.set_values(&v);
            (what, expect)
        }
        5 => {
            // an expected tensor stored with another shape (the same count, or not)
            let t = expected.choose(rng).unwrap().clone();
            let tensor = file.get(&t).unwrap();
            if rng.gen_bool(0.6) {
                let s = reshaped(rng, &tensor.shape);
                let w = format!("`{t}` stored as {s:?} for {:?}", tensor.shape);
                tensor.shape = s;
                (w, Expect::NoPass)
            } else {
                let mut s = tensor.shape.clone();
                let last = s.len() - 1;
                s[last] = if rng.gen_bool(0.5) { s[last] + 1 } else { s[last].saturating_sub(1) };
                let mut v = tensor.values();
                v.resize(numel(&s), 0.25);
                let w = format!("`{t}` stored as {s:?} for {:?}", tensor.shape);
                tensor.shape = s;
                tensor.set_values(&v);
                (w, Expect::NoPass)
            }
        }
        6 => {
            // two expected tensors' values swapped
            let same_len: Vec<(String, String)> = expected
                .iter()
                .flat_map(|a| expected.iter().map(move |b| (a.clone(), b.clone())))
                .filter(|(a, b)| a < b)
                .collect();
            let pairs: Vec<&(String, String)> = same_len
                .iter()
                .filter(|(a, b)| {
                    let la = file.tensors.iter().find(|t| &t.name == a).unwrap().bytes.len();
                    la == file.tensors.iter().find(|t| &t.name == b).unwrap().bytes.len()
                })
                .collect();
            match pairs.choose(rng) {
                Some((a, b)) => {
                    let (a, b) = (a.clone(), b.clone());
                    let va = file.get(&a).unwrap().values();
                    let vb = file.get(&b).unwrap().values();
                    file.get(&a).unwrap().set_values(&vb);
                    file.get(&b).unwrap().set_values(&va);
                    (format!("`{a}` and `{b}` swapped"), verdict(&va, &vb))
                }
                None => ("nothing to swap".into(), Expect::Pass),
            }
        }
        7 => {
            // a tensor removed: an input (the case cannot pass) or an expected one (fewer checks)
            let t = names.choose(rng).unwrap().clone();
            file.tensors.retain(|x| x.name != t);
            let expect = if inputs.contains(&t) { Expect::NoPass } else { Expect::Any };
            (format!("`{t}` removed"), expect)
        }
        8 => {
            // a tensor (mostly an input) reshaped (values resized), renamed, or stored as another dtype
            let t = if rng.gen_bool(0.7) { inputs.choose(rng) } else { names.choose(rng) }.unwrap().clone();
            let tensor = file.get(&t).unwrap();
            match rng.gen_range(0..4) {
                0 | 1 => {
                    let s = match rng.gen_range(0..7) {
                        0 => reshaped(rng, &tensor.shape),
                        1 => vec![],
                        2 => tensor.shape.iter().map(|&d| d + 1).collect(),
                        3 => tensor.shape.get(1..).unwrap_or_default().to_vec(),
                        4 => vec![numel(&tensor.shape)],
                        5 => tensor.shape.iter().map(|&d| d.saturating_sub(1)).collect(),
                        _ => tensor.shape.iter().copied().chain([2]).collect(),
                    };
                    let mut v = tensor.values();
                    v.resize(numel(&s), 0.5);
                    let w = format!("`{t}` reshaped to {s:?} from {:?}", tensor.shape);
                    let expect = match (s == tensor.shape, EXPECTED.contains(&t.as_str())) {
                        (true, _) => Expect::Pass,
                        (false, true) => Expect::NoPass,
                        (false, false) => Expect::Any,
                    };
                    tensor.shape = s;
                    tensor.set_values(&v);
                    (w, expect)
                }
                2 => {
                    let new = *["foo", "y", "grad_y", "x", "weight", "bias", "Y"].choose(rng).unwrap();
                    if names.iter().any(|n| n == new) {
                        return ("rename onto an existing name skipped".into(), Expect::Pass);
                    }
                    tensor.name = new.into();
                    (format!("`{t}` renamed `{new}`"), if inputs.contains(&t) { Expect::NoPass } else { Expect::Any })
                }
                _ => {
                    let v = tensor.values();
                    let (dtype, bytes): (Dtype, Vec<u8>) = match rng.gen_range(0..3) {
                        0 => (Dtype::F64, v.iter().flat_map(|x| (*x as f64).to_le_bytes()).collect()),
                        1 => (Dtype::F16, v.iter().flat_map(|x| ((x.to_bits() >> 16) as u16).to_le_bytes()).collect()),
                        _ => (Dtype::I32, v.iter().flat_map(|x| (*x as i32).to_le_bytes()).collect()),
                    };
                    tensor.dtype = dtype;
                    tensor.bytes = bytes;
                    (format!("`{t}` stored as {dtype:?}"), Expect::NoPass)
                }
            }
        }
        _ => {
            // metadata removed or added
            if rng.gen_bool(0.5) {
                let mut keys: Vec<String> = file.meta.keys().cloned().collect();
                keys.sort();
                let k = keys.choose(rng).unwrap().clone();
                file.meta.remove(&k);
                let expect = if k == "op" { Expect::NoPass } else { Expect::Any };
                (format!("metadata `{k}` removed"), expect)
            } else {
                let k = *["comment", "Stride", "op ", "__proto__"].choose(rng).unwrap();
                file.meta.insert(k.into(), "1".into());
                (format!("metadata `{k}` added"), Expect::Pass)
            }
        }
    }
}

#[test]
fn mutated_golden_cases_never_pass_wrongly_or_panic() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/golden");
    let bases: Vec<PathBuf> = [
        "leaky_relu_slope0p2",
        "conv2d_k3s2p0_bias",
        "conv_transpose2d_k3s2p0_op1_nobias",
        "conv_transpose2d_k4s2p1_bias",
        "batch_norm2d_train",
        "batch_norm2d_eval",
        "linear_bias",
    ]
    .iter()
    .map(|n| dir.join(format!("{n}.safetensors")))
    .collect();
    let files: Vec<StFile> = bases.iter().map(|p| StFile::read(p)).collect();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("mutated.safetensors");
    // the cases pass as they are, also written back by this test's writer
    for file in &files {
        std::fs::write(&path, file.to_bytes()).unwrap();
        let rows = check_golden(&golden::load(&path).unwrap(), Backend::Cpu);
        assert!(rows.iter().all(|r| r.pass()), "an unmutated case fails");
    }
    let mut f = Findings::default();
    for i in 0..GOLDEN_CASES {
        let seed = case_seed(4, i);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let k = rng.gen_range(0..files.len());
        let mut file = files[k].clone();
        let (what, bytes, expect) = if rng.gen_range(0..8) == 0 {
            // bytes of the whole file: anything may happen but a panic
            let mut b = file.to_bytes();
            (mutate_bytes(&mut rng, &mut b, 0), b, Expect::Any)
        } else {
            let (what, expect) = mutate_golden(&mut rng, &mut file);
            (what, file.to_bytes(), expect)
        };
        let name = format!("golden #{i} (seed {seed:#x}, {}): {what}", bases[k].file_stem().unwrap().to_string_lossy());
        if !selected(&name) {
            continue;
        }
        std::fs::write(&path, &bytes).unwrap();
        f.cases += 1;
        match expect {
            Expect::NoPass => f.check("must not pass"),
            Expect::Pass => f.check("must pass"),
            Expect::Any => {}
        }
        if expect == Expect::NoPass
            && (what.starts_with("metadata `negative_slope`") || what.starts_with("metadata `momentum`"))
        {
            f.check("value-changing parameter");
        }
        let Some(r) = f.guard(&name, || golden::load(&path)) else { continue };
        f.count(&r);
        let passed = match &r {
            Err(e) => {
                if !e.to_string().contains("mutated.safetensors") {
                    f.wrong.push(format!("{name}: the error does not name the file: {e}"));
                }
                None
            }
            Ok(case) => {
                let Some(rows) = f.guard(&format!("{name}, audit"), || check_golden(case, Backend::Cpu)) else {
                    continue;
                };
                let failed: Vec<String> = rows
                    .iter()
                    .filter(|r| !r.pass())
                    .map(|r| {
                        format!(
                            "{}: {}",
                            r.tensor,
                            r.cmp.as_ref().map_or_else(|| r.error.clone().unwrap_or_default(), |c| c.to_string())
                        )
                    })
                    .collect();
                Some((!rows.is_empty() && failed.is_empty(), failed))
            }
        };
        match (expect, &passed) {
            (Expect::NoPass, Some((true, _))) => f.wrong.push(format!("{name}: passed the audit")),
            (Expect::Pass, None) => f.wrong.push(format!("{name}: refused, but the values were left equal")),
            (Expect::Pass, Some((false, failed))) => {
                f.wrong.push(format!("{name}: failed, but the values were left equal: {failed:?}"))
            }
            _ => {}
        }
    }
    report(&f, "golden cases", GOLDEN_CASES as usize, 1, &["must not pass", "must pass", "value-changing parameter"]);
}

/// Fails on any finding; then unless each case made its `calls_per_case` loader calls and,
/// when no `LOOPGAN_FUZZ_CASE` narrows the run, all `cases` ran, some loads succeeded, some
/// were refused and each kind of check in `checks` was reached.
fn report(f: &Findings, what: &str, cases: usize, calls_per_case: usize, checks: &[&str]) {
    eprintln!(
        "{what}: {} cases, {} calls, {} Ok, {} refused with a typed error; checks {:?}",
        f.cases, f.run, f.ok, f.refused, f.checked
    );
    let mut all: Vec<&String> = f.panics.iter().collect();
    all.extend(&f.wrong);
    assert!(
        all.is_empty(),
        "{} finding(s) among {what}:\n{}",
        all.len(),
        all.iter().map(|s| s.as_str()).collect::<Vec<_>>().join("\n")
    );
    assert_eq!(f.run, f.cases * calls_per_case, "{what}: {} cases should make {calls_per_case} calls each", f.cases);
    match filter() {
        // replaying: the other families select nothing
        Some(p) if f.cases == 0 => eprintln!("{what}: no case name starts with LOOPGAN_FUZZ_CASE={p:?}"),
        Some(_) => {}
        None => {
            assert_eq!(f.cases, cases, "{what}: {} of {cases} cases ran", f.cases);
            assert!(f.ok > 0 && f.refused > 0, "{what}: {} loads, {} refusals: both must occur", f.ok, f.refused);
            for c in checks {
                assert!(f.checked.get(c).is_some_and(|&n| n > 0), "{what}: no case reached the check {c:?}");
            }
        }
    }
}
