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

/// A real case's metadata and tensors (name, shape, values), to modify and write back.
type Tensors = Vec<(String, Vec<usize>, Vec<f32>)>;

fn read_case(file: &str) -> (std::collections::HashMap<String, String>, Tensors) {
    let bytes = std::fs::read(golden_dir().join(file)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut tensors: Tensors = st
        .tensors()
        .into_iter()
        .map(|(name, v)| {
            let data = v.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            (name, v.shape().to_vec(), data)
        })
        .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    (header.metadata().clone().unwrap_or_default(), tensors)
}

fn write_owned(dir: &Path, name: &str, meta: &std::collections::HashMap<String, String>, tensors: &Tensors) -> PathBuf {
    let meta: Vec<(&str, &str)> = meta.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
    let tensors: Vec<(&str, Vec<usize>, Vec<f32>)> =
        tensors.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.clone())).collect();
    write_case(dir, name, &meta, &tensors)
}

fn tensor_mut<'a>(tensors: &'a mut Tensors, name: &str) -> &'a mut (String, Vec<usize>, Vec<f32>) {
    tensors.iter_mut().find(|t| t.0 == name).unwrap()
}

/// What a row says: its comparison (with the reason it failed) and its error.
fn message(r: &loopgan::audit::Row) -> String {
    format!("{} {}", r.cmp.as_ref().map(|c| c.to_string()).unwrap_or_default(), r.error.as_deref().unwrap_or(""))
}

/// The failed rows of a case file checked on the CPU backend.
fn failed_rows(path: &Path) -> Vec<loopgan::audit::Row> {
    check_golden(&golden::load(path).unwrap(), Backend::Cpu).into_iter().filter(|r| !r.pass()).collect()
}

fn audit_cli(dir: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_loopgan"))
        .args(["audit", "--backend", "cpu", "--golden-only", "--golden"])
        .arg(dir)
        .env_remove("LOOPGAN_SGEMM_ISA")
        .output()
        .unwrap()
}

/// A real case written back unchanged by the helpers above still passes (so the failures
/// below come from the change alone).
#[test]
fn rewritten_golden_case_still_passes() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let (meta, tensors) = read_case("conv_transpose2d_k4s2p1_bias.safetensors");
    let p = write_owned(dir.path(), "unchanged", &meta, &tensors);
    let rows = check_golden(&golden::load(&p).unwrap(), Backend::Cpu);
    assert_eq!(rows.len(), 4);
    assert_rows(&rows);
    let out = audit_cli(dir.path());
    assert!(out.status.success(), "{}", common::text(&out));
}

/// An infinite expected value made the bound infinite, so any kernel output passed.
#[test]
fn infinite_expected_value_fails_naming_the_tensor() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let (meta, mut tensors) = read_case("conv2d_k4s2p1_bias.safetensors");
    let y = tensor_mut(&mut tensors, "y");
    y.2.iter_mut().for_each(|v| *v += 1e6);
    y.2[7] = f32::INFINITY;
    let p = write_owned(dir.path(), "inf_y", &meta, &tensors);
    let bad = failed_rows(&p);
    assert_eq!(bad.len(), 1, "{:?}", bad.iter().map(message).collect::<Vec<_>>());
    let msg = message(&bad[0]);
    assert_eq!(bad[0].tensor, "y");
    assert!(msg.contains("`y`") && msg.contains("[7]") && msg.contains("finite"), "{msg}");

    let out = audit_cli(dir.path());
    let text = common::text(&out);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("FAILED") && text.contains("`y`") && text.contains("finite"), "{text}");
}

#[test]
fn nan_expected_value_fails() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    for (file, tensor) in [("leaky_relu_slope0p2.safetensors", "grad_x"), ("batch_norm2d_train.safetensors", "y")] {
        let (meta, mut tensors) = read_case(file);
        tensor_mut(&mut tensors, tensor).2[3] = f32::NAN;
        let p = write_owned(dir.path(), "nan", &meta, &tensors);
        let bad = failed_rows(&p);
        assert_eq!(bad.len(), 1, "{file}: {:?}", bad.iter().map(message).collect::<Vec<_>>());
        assert_eq!(bad[0].tensor, tensor);
        let msg = message(&bad[0]);
        assert!(msg.contains(&format!("`{tensor}`")) && msg.contains("[3]") && msg.contains("NaN"), "{msg}");
    }
}

/// An expected tensor with the right element count but another shape used to pass; one
/// with another count failed as "max |err| inf" without naming the shapes.
#[test]
fn expected_tensor_of_another_shape_fails_naming_both_shapes() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let (meta, tensors) = read_case("conv_transpose2d_k4s2p1_bias.safetensors");
    let mut flat = tensors.clone();
    tensor_mut(&mut flat, "grad_x").1 = vec![160];
    let p = write_owned(dir.path(), "flat_grad_x", &meta, &flat);
    let bad = failed_rows(&p);
    assert_eq!(bad.len(), 1, "{:?}", bad.iter().map(message).collect::<Vec<_>>());
    assert_eq!(bad[0].tensor, "grad_x");
    let msg = message(&bad[0]);
    assert!(msg.contains("shape [160] expected, the kernel gives [2, 5, 4, 4]"), "{msg}");

    let mut short = tensors.clone();
    let gw = tensor_mut(&mut short, "grad_weight");
    gw.1 = vec![5, 3, 4, 3];
    gw.2.truncate(180);
    let p = write_owned(dir.path(), "short_grad_weight", &meta, &short);
    let bad = failed_rows(&p);
    assert_eq!(bad.len(), 1);
    let msg = message(&bad[0]);
    assert!(msg.contains("[5, 3, 4, 3]") && msg.contains("[5, 3, 4, 4]"), "{msg}");

    let out = audit_cli(dir.path());
    let text = common::text(&out);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("shape [160] expected, the kernel gives [2, 5, 4, 4]"), "{text}");
}

/// Inputs whose shapes do not fit the op are refused when the file is loaded, naming the tensor.
#[test]
fn inputs_that_do_not_fit_the_op_are_load_errors() {
    common::poison_pool();
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, Vec<usize>, usize); 5] = [
        ("conv2d_k4s2p1_bias.safetensors", "weight", vec![5, 3, 16], 240),
        ("conv2d_k4s2p1_bias.safetensors", "bias", vec![1, 5], 5),
        ("conv2d_k4s2p1_bias.safetensors", "grad_y", vec![2, 5, 8, 2], 160),
        ("batch_norm2d_train.safetensors", "running_var", vec![1, 3], 3),
        ("linear_bias.safetensors", "x", vec![0], 0),
    ];
    for (file, tensor, shape, len) in cases {
        let (meta, mut tensors) = read_case(file);
        let t = tensor_mut(&mut tensors, tensor);
        t.1 = shape.clone();
        t.2.resize(len, 0.5);
        let p = write_owned(dir.path(), "misfit", &meta, &tensors);
        let e = file_error(&p);
        assert!(e.contains(&format!("`{tensor}`")) && e.contains(&format!("{shape:?}")), "{file} {tensor}: {e}");
    }
    // batch norm on an x that is not 4-D used to panic in the audit
    let (meta, mut tensors) = read_case("batch_norm2d_train.safetensors");
    for name in ["x", "grad_y", "y", "grad_x"] {
        tensor_mut(&mut tensors, name).1 = vec![360];
    }
    let e = file_error(&write_owned(dir.path(), "flat_bn", &meta, &tensors));
    assert!(e.contains("`x`") && e.contains("[360]"), "{e}");
}
