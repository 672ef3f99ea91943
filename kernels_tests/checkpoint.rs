//! Checkpoints: a bit-exact round trip with optimizer state, atomic writes, and
//! clear errors for missing, truncated, corrupted or mismatched files.

mod common;

use loopgan::nn::checkpoint;
use loopgan::nn::optim::{Optimizer, OptimizerKind};
use loopgan::nn::store;
use loopgan::tape::Param;
use loopgan::{Backend, Error, Tensor};
use serde_json::json;
use std::path::Path;

fn odd_values(n: usize, seed: u32) -> Vec<f32> {
    // subnormals, signed zeros and values with every mantissa bit pattern
    (0..n as u32)
        .map(|i| match i % 5 {
            0 => f32::from_bits(i.wrapping_mul(2_654_435_761).wrapping_add(seed) & 0x807f_ffff | 0x3c00_0000),
            1 => -0.0,
            2 => f32::from_bits(1 + i),
            _ => (i as f32 + seed as f32) * -0.37,
        })
        .collect()
}

fn params(backend: Backend) -> Vec<Param> {
    vec![
        Param::new("g_ab.enc1.conv.weight", Tensor::new(&[4, 3, 4, 4], odd_values(192, 1), backend).unwrap()),
        Param::new("d_a.fc1.bias", Tensor::new(&[7], odd_values(7, 2), backend).unwrap()),
    ]
}

fn bits(t: &Tensor) -> Vec<u32> {
    t.to_vec().unwrap().iter().map(|v| v.to_bits()).collect()
}

fn trained(backend: Backend) -> (Vec<Param>, Optimizer) {
    let ps = params(backend);
    let mut opt = Optimizer::new(OptimizerKind::adam(1e-3), ps.clone());
    for p in &ps {
        let shape = p.shape();
        let n = shape.iter().product();
        p.borrow_mut().grad = Some(Tensor::new(&shape, odd_values(n, 9), backend).unwrap());
    }
    opt.step().unwrap();
    opt.step().unwrap();
    (ps, opt)
}

fn save(path: &Path, ps: &[Param], opt: Option<&Optimizer>, rm: &Tensor) {
    let config =
        json!({"image_channels": 3, "image_height": 64, "image_width": 64, "base_channels": 8, "feature_dim": 16});
    store::save(path, ps, &[("g_ab.enc2.bn.running_mean".into(), rm)], opt, &config, 17).unwrap();
}

fn round_trip(backend: Backend) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.safetensors");
    let (ps, opt) = trained(backend);
    let rm = Tensor::new(&[5], odd_values(5, 3), backend).unwrap();
    save(&path, &ps, Some(&opt), &rm);
    let ck = checkpoint::load(&path).unwrap();
    assert_eq!(ck.step, 17);
    assert_eq!(ck.config["base_channels"], 8);
    let fresh = params(backend);
    fresh.iter().for_each(|p| p.borrow_mut().value = Tensor::zeros(&p.shape(), backend).unwrap());
    let mut opt2 = Optimizer::new(OptimizerKind::adam(1e-3), fresh.clone());
    store::restore(&ck, &fresh, Some(&mut opt2), backend).unwrap();
    assert_eq!(opt2.steps, 2);
    for (a, b) in ps.iter().zip(&fresh) {
        let (a, b) = (a.borrow(), b.borrow());
        assert_eq!(bits(&a.value), bits(&b.value), "{} value", a.name);
        assert_eq!((a.state.len(), b.state.len()), (2, 2), "{} state", a.name);
        for ((na, ta), (nb, tb)) in a.state.iter().zip(&b.state) {
            assert_eq!(na, nb);
            assert_eq!(bits(ta), bits(tb), "{} state {na}", a.name);
        }
    }
    let rm2 = store::restore_buffer(&ck, "g_ab.enc2.bn.running_mean", &[5], backend).unwrap();
    assert_eq!(bits(&rm), bits(&rm2));
}

#[test]
fn round_trip_is_bit_exact_on_both_backends() {
    round_trip(Backend::Cpu);
    if common::gpu_available() {
        round_trip(Backend::Gpu);
    }
}

fn file_err(r: Result<impl std::fmt::Debug, Error>) -> String {
    match r {
        Err(e @ Error::File { .. }) => e.to_string(),
        other => panic!("expected a file error, got {other:?}"),
    }
}

#[test]
fn bad_checkpoints_are_errors_naming_file_and_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ck.safetensors");
    let (ps, opt) = trained(Backend::Cpu);
    let rm = Tensor::from_vec(&[5], vec![0.5; 5]).unwrap();
    save(&path, &ps, Some(&opt), &rm);
    let good = std::fs::read(&path).unwrap();

    let e = file_err(checkpoint::load(&dir.path().join("missing.safetensors")));
    assert!(e.contains("missing.safetensors") && e.contains("no such"), "{e}");

    let truncated = dir.path().join("truncated.safetensors");
    std::fs::write(&truncated, &good[..good.len() - 10]).unwrap();
    let e = file_err(checkpoint::load(&truncated));
    assert!(e.contains("truncated.safetensors"), "{e}");

    let corrupted = dir.path().join("corrupted.safetensors");
    let mut bad = good.clone();
    let n = bad.len();
    bad[n - 3] ^= 0x10; // one bit of the last tensor's data
    std::fs::write(&corrupted, &bad).unwrap();
    let e = file_err(checkpoint::load(&corrupted));
    assert!(e.contains("corrupted.safetensors") && e.contains("checksum"), "{e}");

    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"not a checkpoint at all").unwrap();
    file_err(checkpoint::load(&garbage));

    let ck = checkpoint::load(&path).unwrap();
    let wrong = vec![Param::new("g_ab.enc1.conv.weight", Tensor::zeros(&[4, 3, 3, 3], Backend::Cpu).unwrap())];
    let e = file_err(store::restore(&ck, &wrong, None, Backend::Cpu));
    assert!(e.contains("g_ab.enc1.conv.weight") && e.contains("[4, 3, 4, 4]") && e.contains("[4, 3, 3, 3]"), "{e}");
    let absent = vec![Param::new("g_ba.enc1.conv.weight", Tensor::zeros(&[1], Backend::Cpu).unwrap())];
    let e = file_err(store::restore(&ck, &absent, None, Backend::Cpu));
    assert!(e.contains("missing tensor `g_ba.enc1.conv.weight`"), "{e}");
}

#[test]
fn diverged_values_are_refused_and_the_old_checkpoint_survives() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ck.safetensors");
    let (ps, opt) = trained(Backend::Cpu);
    let rm = Tensor::from_vec(&[5], vec![0.5; 5]).unwrap();
    save(&path, &ps, Some(&opt), &rm);
    let before = std::fs::read(&path).unwrap();
    ps[1].borrow_mut().value = Tensor::from_vec(&[7], vec![1.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
    let config = json!({});
    let e = file_err(store::save(&path, &ps, &[], Some(&opt), &config, 18));
    assert!(e.contains("d_a.fc1.bias") && e.contains("NaN"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), before, "the good checkpoint was touched");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().filter_map(|e| e.ok()).collect();
    assert_eq!(leftovers.len(), 1, "a temp file was left behind");
}

#[test]
fn checkpoint_without_optimizer_state_starts_the_optimizer_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("weights.safetensors");
    let (ps, _) = trained(Backend::Cpu);
    let rm = Tensor::from_vec(&[5], vec![0.5; 5]).unwrap();
    save(&path, &ps, None, &rm);
    let ck = checkpoint::load(&path).unwrap();
    assert!(!ck.tensors.keys().any(|k| k.starts_with("adam.")));
    let fresh = params(Backend::Cpu);
    let mut opt = Optimizer::new(OptimizerKind::adam(1e-3), fresh.clone());
    store::restore(&ck, &fresh, Some(&mut opt), Backend::Cpu).unwrap();
    assert_eq!(opt.steps, 0);
    assert!(fresh.iter().all(|p| p.borrow().state.is_empty()));
    assert_eq!(bits(&fresh[0].borrow().value), bits(&ps[0].borrow().value));
}

/// The same tensors and metadata give the same file, byte for byte, with the metadata keys in
/// sorted order (safetensors takes them as a HashMap, whose order changes from map to map).
#[test]
fn a_checkpoint_is_the_same_bytes_every_time() {
    let dir = tempfile::tempdir().unwrap();
    let (ps, opt) = trained(Backend::Cpu);
    let rm = Tensor::from_vec(&[5], vec![0.5; 5]).unwrap();
    let files: Vec<Vec<u8>> = (0..8)
        .map(|i| {
            let path = dir.path().join(format!("{i}.safetensors"));
            save(&path, &ps, Some(&opt), &rm);
            std::fs::read(&path).unwrap()
        })
        .collect();
    assert!(files.iter().all(|f| f == &files[0]), "the saves differ");
    let n = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&files[0][8..8 + n]).unwrap();
    let at = |key: &str| header.find(&format!("\"{key}\":")).unwrap_or_else(|| panic!("{key} missing: {header}"));
    let keys = ["config", "crc32", "optimizer_steps", "step"];
    assert!(keys.windows(2).all(|w| at(w[0]) < at(w[1])), "metadata keys not sorted: {header}");
    assert!(checkpoint::load(&dir.path().join("0.safetensors")).is_ok());
}
