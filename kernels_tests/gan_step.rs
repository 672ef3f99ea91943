//! One training step against an external reference: `loopgan train --optimizer sgd
//! --lr 1 --batch N --steps 1` on the fixture's folders of N images must change every
//! weight by exactly the gradient of the step's losses, both taken at the same parameters —
//! the G loss (both translations' BCE against "real" plus the cycle MSEs) into the
//! generators, the D loss (BCE of the real and the detached fake images) into the
//! discriminators — that `data/gan_step/make_gan_step.py`
//! computed in JAX (float64). Batch-norm running statistics are buffers, not
//! parameters: they must move by the momentum update instead, checked against the
//! same reference. Runs the real binary; needs no Python (the fixture is committed).

mod common;

use loopgan::nn::checkpoint::{self, Checkpoint};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A gradient passes when max |(init − after) − expected| ≤ ATOL + RTOL·max |expected|.
/// Measured errors are ≤ 4e-7 on both backends (f32 rounding of the update and of
/// the forward); the tolerance leaves a margin of ten or more while a wrong term,
/// a missing detach or a wrong batch-norm formula moves gradients by 1e-4 and up.
const ATOL: f64 = 1e-6;
const RTOL: f64 = 1e-4;
/// Running statistics after the step: the same rule, tighter (they are plain means).
const STAT_ATOL: f64 = 1e-6;
const STAT_RTOL: f64 = 1e-5;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gan_step")
}

fn load(path: &Path) -> Checkpoint {
    checkpoint::load(path).unwrap_or_else(|e| panic!("{e}"))
}

fn is_running_stat(name: &str) -> bool {
    name.ends_with(".running_mean") || name.ends_with(".running_var")
}

/// Images per folder: the batch, so that the one step sees every image once.
fn images_in(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
        .count()
}

/// Runs the one SGD step with the CLI; returns the run folder's checkpoint (and the
/// temp dir that holds it).
fn one_step(backend: &str) -> (tempfile::TempDir, PathBuf) {
    let fx = fixture();
    let n = images_in(&fx.join("a"));
    assert_eq!(n, images_in(&fx.join("b")), "the fixture's folders must hold as many images");
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let out = Command::new(env!("CARGO_BIN_EXE_loopgan"))
        .arg("train")
        .args(["--a".as_ref(), fx.join("a").as_os_str()])
        .args(["--b".as_ref(), fx.join("b").as_os_str()])
        .args(["--out".as_ref(), run.as_os_str()])
        .args(["--init".as_ref(), fx.join("init.safetensors").as_os_str()])
        .args([
            "--recipe",
            "paper",
            "--batch",
            &n.to_string(),
            "--steps",
            "1",
            "--optimizer",
            "sgd",
            "--lr",
            "1",
            "--backend",
            backend,
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "loopgan train --backend {backend} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (tmp, run)
}

/// max |got − want| with its index, and max |want|, by `audit::compare`'s rule: the error
/// is infinite when either side holds NaN or ±inf or the lengths differ.
fn worst(got: &[f64], want: &[f32]) -> (f64, usize, f64) {
    let c = loopgan::audit::compare(got, &loopgan::audit::compare::widen(want), loopgan::audit::Tol::new(0.0, 0.0));
    (c.max_abs_err, c.worst_index.min(got.len().saturating_sub(1)), c.max_abs_expected)
}

/// `g_ab.enc2.bn.weight` → `g.enc.bn.weight`: generators and discriminators, by layer kind
/// (the layer's number dropped) and parameter.
fn group(name: &str) -> String {
    let mut parts = name.split('.');
    let net = if parts.next().is_some_and(|n| n.starts_with("g_")) { "g" } else { "d" };
    let layer: String = parts.next().unwrap_or("").chars().filter(|c| !c.is_ascii_digit()).collect();
    format!("{net}.{layer}.{}", parts.collect::<Vec<_>>().join("."))
}

fn check_step(backend: &str) {
    let fx = fixture();
    let init = load(&fx.join("init.safetensors"));
    let grads = load(&fx.join("expected_grads.safetensors"));
    let stats = load(&fx.join("expected_running_stats.safetensors"));
    let (_tmp, run) = one_step(backend);
    let after = load(&run.join("checkpoint.safetensors"));
    assert_eq!(after.step, 1, "{backend}: the run should have taken one step");

    // the running statistics are buffers: never in the gradients, all in the stats file
    let params: Vec<&String> = init.tensors.keys().filter(|k| !is_running_stat(k)).collect();
    let buffers: Vec<&String> = init.tensors.keys().filter(|k| is_running_stat(k)).collect();
    assert_eq!(grads.tensors.keys().collect::<Vec<_>>(), params, "expected gradients ≠ the checkpoint's parameters");
    assert_eq!(stats.tensors.keys().collect::<Vec<_>>(), buffers, "expected statistics ≠ the checkpoint's buffers");
    assert!(
        !buffers.is_empty() && params.iter().any(|p| p.starts_with("g_")) && params.iter().any(|p| p.starts_with("d_"))
    );

    let mut failures = Vec::new();
    let mut groups: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    eprintln!("{backend}: {:<28} {:>10} {:>10} {:>10}", "parameter", "max err", "max |g|", "tol");
    for name in &params {
        let (shape, w0) = &init.tensors[*name];
        let w1 = after.get(name, shape).unwrap_or_else(|e| panic!("{e}"));
        let want = grads.get(name, shape).unwrap_or_else(|e| panic!("{e}"));
        let step: Vec<f64> = w0.iter().zip(w1).map(|(&a, &b)| a as f64 - b as f64).collect();
        let (err, at, scale) = worst(&step, want);
        let tol = ATOL + RTOL * scale;
        eprintln!("{backend}: {name:<28} {err:>10.2e} {scale:>10.2e} {tol:>10.2e}");
        // a gradient too small to see through the tolerance would make the check vacuous
        assert!(scale > 10.0 * ATOL, "fixture: the expected gradient of {name} is only {scale:e}");
        let g = groups.entry(group(name)).or_default();
        *g = (g.0.max(err), g.1.max(err / scale));
        // asked as "within", so a NaN bound fails too
        let within = err <= tol;
        if !within {
            failures.push(format!(
                "{name}{shape:?}: |(init − after) − expected| = {err:.3e} > tol {tol:.3e} at flat index {at} \
                 (init − after {:.6e}, expected {:.6e})",
                step[at], want[at]
            ));
        }
    }
    for (g, (err, rel)) in &groups {
        eprintln!("{backend}: group {g:<18} max err {err:.2e} (relative to the tensor's max |g|: {rel:.2e})");
    }

    let mut stat_err = 0.0f64;
    for name in &buffers {
        let (shape, r0) = &init.tensors[*name];
        let r1 = after.get(name, shape).unwrap_or_else(|e| panic!("{e}"));
        let want = stats.get(name, shape).unwrap_or_else(|e| panic!("{e}"));
        let got: Vec<f64> = r1.iter().map(|&v| v as f64).collect();
        let (err, at, scale) = worst(&got, want);
        let tol = STAT_ATOL + STAT_RTOL * scale;
        stat_err = stat_err.max(err);
        let moved = r0.iter().zip(r1).map(|(&a, &b)| (a - b).abs()).fold(0.0f32, f32::max);
        if moved < 1e-4 {
            failures.push(format!("{name}: the running statistic did not move ({moved:e}); train mode must update it"));
        }
        // asked as "within", so a NaN bound fails too
        let within = err <= tol;
        if !within {
            failures.push(format!(
                "{name}{shape:?}: running statistic off by {err:.3e} > tol {tol:.3e} at index {at} \
                 (got {:.6e}, expected {:.6e})",
                got[at], want[at]
            ));
        }
    }

    eprintln!("{backend}: {} running statistics, max err {stat_err:.2e}", buffers.len());

    // the loss terms in losses.csv are the reference's (stored in its metadata)
    let csv = std::fs::read_to_string(run.join("losses.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let row: Vec<&str> = lines.next().expect("losses.csv has a row for step 1").split(',').collect();
    assert_eq!(row.len(), header.len(), "losses.csv: the row for step 1 has another field count than its header");
    for (col, v) in header.iter().zip(&row).skip(1) {
        // terms the paper's step lacks (identity, structure, place) are off in it: 0
        let want: f64 = match grads.metadata.get(*col) {
            Some(w) => w.parse().unwrap(),
            None if ["identity", "structure", "place"].contains(col) => 0.0,
            None => panic!("reference lacks loss {col}"),
        };
        let got: f64 = v.parse().unwrap();
        // asked as "within", so a NaN fails
        let within = (got - want).abs() <= 1e-5 * want.abs().max(1.0);
        if !within {
            failures.push(format!("loss {col}: losses.csv has {got}, the reference {want}"));
        }
    }

    assert!(failures.is_empty(), "{backend}: {} mismatches:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn one_sgd_step_is_the_reference_gradient_on_cpu() {
    common::poison_pool();
    check_step("cpu");
}

#[test]
fn one_sgd_step_is_the_reference_gradient_on_gpu() {
    common::poison_pool();
    if common::gpu_available() {
        check_step("gpu");
    }
}
