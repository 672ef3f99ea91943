//! The audit against golden cases made with JAX (data/golden, see its README):
//! both backends, the CLI's JSON, and errors for malformed case files.

mod common;

use common::{assert_rows, gpu_available};
use loopgan::audit::{check_golden, golden};
use loopgan::{Backend, Error};
use std::path::{Path, PathBuf};
use std::process::Command;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/golden")
}

fn load_all() -> Vec<golden::GoldenCase> {
    golden::list(&golden_dir()).unwrap().iter().map(|p| golden::load(p).unwrap()).collect()
}

#[test]
fn every_op_has_golden_cases() {
    common::poison_pool();
    let cases = load_all();
    for op in ["conv2d", "conv_transpose2d", "batch_norm2d", "leaky_relu", "linear"] {
        assert!(cases.iter().filter(|c| c.op.op_name() == op).count() >= 2, "fewer than 2 golden cases for {op}");
    }
}

#[test]
fn cpu_backend_matches_golden_cases() {
    common::poison_pool();
    let rows: Vec<_> = load_all().iter().flat_map(|c| check_golden(c, Backend::Cpu)).collect();
    assert!(rows.len() >= 40, "only {} tensors checked", rows.len());
    assert_rows(&rows);
}

#[test]
fn gpu_backend_matches_golden_cases() {
    common::poison_pool();
    if gpu_available() {
        assert_rows(&load_all().iter().flat_map(|c| check_golden(c, Backend::Gpu)).collect::<Vec<_>>());
    }
}

/// A golden case whose expected output was altered must fail: the audit can say no.
#[test]
fn altered_golden_case_fails() {
    common::poison_pool();
    let mut case = golden::load(&golden_dir().join("conv2d_k4s2p1_bias.safetensors")).unwrap();
    case.expected.iter_mut().find(|(n, _)| *n == "grad_weight").unwrap().1[5] += 1e-2;
    let rows = check_golden(&case, Backend::Cpu);
    let bad: Vec<_> = rows.iter().filter(|r| !r.pass()).collect();
    assert_eq!(bad.len(), 1);
    assert_eq!(bad[0].tensor, "grad_weight");
    assert_eq!(bad[0].cmp.as_ref().unwrap().worst_index, 5);
}

fn write_case(dir: &Path, name: &str, meta: &[(&str, &str)], tensors: &[(&str, Vec<usize>, Vec<f32>)]) -> PathBuf {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| t.2.iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .zip(&bytes)
        .map(|(t, b)| {
            (t.0.to_string(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, t.1.clone(), b).unwrap())
        })
        .collect();
    let meta = meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    let path = dir.join(format!("{name}.safetensors"));
    safetensors::serialize_to_file(views, &Some(meta), &path).unwrap();
    path
}

fn file_error(path: &Path) -> String {
    match golden::load(path) {
        Err(e @ Error::File { .. }) => e.to_string(),
        other => panic!("expected a file error, got {other:?}"),
    }
}

#[test]
fn malformed_golden_files_are_errors_naming_the_file() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let x = ("x", vec![1, 1, 2, 2], vec![1.0; 4]);
    let y = ("y", vec![1, 1, 2, 2], vec![1.0; 4]);
    let p = write_case(dir.path(), "no_op", &[], &[x.clone(), y.clone()]);
    assert!(file_error(&p).contains("no_op.safetensors") && file_error(&p).contains("`op`"));
    let p = write_case(dir.path(), "bad_op", &[("op", "conv3d")], &[x.clone(), y.clone()]);
    assert!(file_error(&p).contains("conv3d"));
    let p = write_case(dir.path(), "no_weight", &[("op", "conv2d")], &[x.clone(), y.clone()]);
    assert!(file_error(&p).contains("`weight`"));
    let p = write_case(
        dir.path(),
        "bad_stride",
        &[("op", "leaky_relu"), ("negative_slope", "abc")],
        &[x.clone(), y.clone()],
    );
    assert!(file_error(&p).contains("negative_slope"));
    let p = write_case(
        dir.path(),
        "no_grad_y",
        &[("op", "leaky_relu")],
        &[x.clone(), ("grad_x", vec![1, 1, 2, 2], vec![1.0; 4])],
    );
    assert!(file_error(&p).contains("grad_y"));
    let truncated = dir.path().join("truncated.safetensors");
    let good = std::fs::read(golden_dir().join("leaky_relu_slope0p2.safetensors")).unwrap();
    std::fs::write(&truncated, &good[..good.len() / 2]).unwrap();
    assert!(file_error(&truncated).contains("truncated.safetensors"));
    let empty = tempfile::tempdir().unwrap();
    assert!(matches!(golden::list(empty.path()), Err(Error::File { .. })));
}

/// A case with dilation 2 runs as a failed row with a typed error, not a panic.
#[test]
fn unsupported_golden_parameters_fail_cleanly() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let p = write_case(
        dir.path(),
        "dilated",
        &[("op", "conv2d"), ("dilation", "2")],
        &[
            ("x", vec![1, 1, 5, 5], vec![1.0; 25]),
            ("weight", vec![1, 1, 3, 3], vec![1.0; 9]),
            ("y", vec![1, 1, 1, 1], vec![9.0]),
        ],
    );
    let rows = check_golden(&golden::load(&p).unwrap(), Backend::Cpu);
    assert_eq!(rows.len(), 1);
    assert!(!rows[0].pass() && rows[0].error.as_deref().unwrap().contains("dilation 2"), "{:?}", rows[0].error);
}

#[test]
fn cli_audit_writes_documented_json() {
    common::poison_pool();
    let out = tempfile::tempdir().unwrap();
    let json = out.path().join("out.json");
    let backend = if gpu_available() { "all" } else { "cpu" };
    let status = Command::new(env!("CARGO_BIN_EXE_loopgan"))
        .args(["audit", "--backend", backend, "--golden-only", "--golden"])
        .arg(golden_dir())
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap()
        .status;
    assert!(status.success());
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["pass"], true);
    let rows = v["golden"].as_array().unwrap();
    let backends = if backend == "all" { 2 } else { 1 };
    assert_eq!(rows.len(), backends * load_all().iter().map(|c| c.expected.len()).sum::<usize>());
    for r in rows {
        for key in ["case", "op", "backend", "tensor", "max_abs_err", "max_abs_expected", "pass"] {
            assert!(!r[key].is_null(), "row lacks {key}: {r}");
        }
        assert!(["cpu", "gpu"].contains(&r["backend"].as_str().unwrap()));
    }
    assert!(rows.iter().any(|r| r["case"] == "batch_norm2d_train_mean1000" && r["tensor"] == "new_running_var"));

    // an altered case makes the command fail
    let bad = tempfile::tempdir().unwrap();
    let mut case = std::fs::read(golden_dir().join("leaky_relu_slope0p2.safetensors")).unwrap();
    let n = case.len();
    case[n - 1] ^= 0x40; // flip a bit of the last value (an expected or input float)
    std::fs::write(bad.path().join("flipped.safetensors"), case).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_loopgan"))
        .args(["audit", "--backend", "cpu", "--golden-only", "--golden"])
        .arg(bad.path())
        .output()
        .unwrap();
    assert!(!out.status.success(), "a corrupted expected value must fail the audit");
    assert!(String::from_utf8_lossy(&out.stdout).contains("FAILED"), "the table says what failed");
}
