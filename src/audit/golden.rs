//! Golden cases: `*.safetensors` files made by another framework (PyTorch, JAX, …), which
//! `loopgan audit --golden DIR` checks the kernels against.
//!
//! Metadata `op` (conv2d, conv_transpose2d, batch_norm2d, leaky_relu, linear) and the op's parameters as decimal strings; input tensors `x`,
//! `weight`, `bias`, `running_mean`, `running_var`, `grad_y`; expected tensors
//! `y`, `grad_x`, `grad_weight`, `grad_bias`, `new_running_mean`, `new_running_var`.

use super::cases::{Inputs, OpCase};
use super::compare::Tol;
use crate::error::{Error, Result};
use crate::shape::{Conv2d, ConvTranspose2d, Mode};
use safetensors::{Dtype, SafeTensors};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One loaded golden case.
#[derive(Clone, Debug)]
pub struct GoldenCase {
    /// File name without `.safetensors`.
    pub name: String,
    pub path: PathBuf,
    pub op: OpCase,
    pub inputs: Inputs,
    /// Expected tensors by name, in file order of [`EXPECTED`].
    pub expected: Vec<(&'static str, Vec<f32>)>,
}

/// Names of expected tensors, in report order.
pub const EXPECTED: [&str; 6] = ["y", "grad_x", "grad_weight", "grad_bias", "new_running_mean", "new_running_var"];

/// Tolerance of an expected tensor: rtol 1e-4, atol 1e-5; batch-norm gradients rtol 1e-3.
pub fn tolerance(op: &OpCase, tensor: &str) -> Tol {
    match op {
        OpCase::BatchNorm2d { .. } if tensor.starts_with("grad_") => Tol::new(1e-5, 1e-3),
        _ => Tol::new(1e-5, 1e-4),
    }
}

fn ferr<T>(path: &Path, msg: impl Into<String>) -> Result<T> {
    Err(Error::File { path: path.display().to_string(), msg: msg.into() })
}

/// The `*.safetensors` files in `dir`, sorted by name.
pub fn list(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).or_else(|e| ferr(dir, format!("cannot read the golden folder: {e}")))?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    v.sort();
    if v.is_empty() {
        return ferr(dir, "no *.safetensors golden cases in this folder");
    }
    Ok(v)
}

/// Loads one case; a malformed file is an error naming the file and, where one is at fault, the tensor.
pub fn load(path: &Path) -> Result<GoldenCase> {
    let bytes = std::fs::read(path).or_else(|e| ferr(path, format!("cannot read: {e}")))?;
    let st = SafeTensors::deserialize(&bytes).or_else(|e| ferr(path, format!("not a valid safetensors file: {e}")))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).or_else(|e| ferr(path, format!("bad header: {e}")))?;
    let meta: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
    let mut tensors: HashMap<String, (Vec<usize>, Vec<f32>)> = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return ferr(path, format!("tensor `{name}` has dtype {:?}; golden tensors must be F32", view.dtype()));
        }
        let data: Vec<f32> =
            view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        tensors.insert(name, (view.shape().to_vec(), data));
    }
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let num = |key: &str| -> Result<Option<f64>> {
        meta.get(key)
            .map(|v| {
                v.trim().parse::<f64>().or_else(|_| ferr(path, format!("metadata `{key}` = {v:?} is not a number")))
            })
            .transpose()
    };
    let int = |key: &str, default: usize| -> Result<usize> {
        match num(key)? {
            None => Ok(default),
            Some(v) if v >= 0.0 && v.fract() == 0.0 => Ok(v as usize),
            Some(v) => ferr(path, format!("metadata `{key}` = {v} must be a non-negative integer")),
        }
    };
    let shape = |t: &str| -> Result<Vec<usize>> {
        tensors.get(t).map(|x| x.0.clone()).ok_or(()).or_else(|_| ferr(path, format!("missing input tensor `{t}`")))
    };
    let data = |t: &str| tensors.get(t).map(|x| x.1.clone());
    let op_name = meta.get("op").cloned().ok_or(()).or_else(|_| ferr(path, "metadata has no `op`"))?;
    let op = match op_name.as_str() {
        "conv2d" => OpCase::Conv2d {
            x: shape("x")?,
            weight: shape("weight")?,
            bias: tensors.contains_key("bias"),
            p: Conv2d {
                stride: int("stride", 1)?,
                padding: int("padding", 0)?,
                dilation: int("dilation", 1)?,
                groups: int("groups", 1)?,
            },
        },
        "conv_transpose2d" => OpCase::ConvTranspose2d {
            x: shape("x")?,
            weight: shape("weight")?,
            bias: tensors.contains_key("bias"),
            p: ConvTranspose2d {
                stride: int("stride", 1)?,
                padding: int("padding", 0)?,
                output_padding: int("output_padding", 0)?,
                dilation: int("dilation", 1)?,
                groups: int("groups", 1)?,
            },
        },
        "batch_norm2d" => {
            let mode = match meta.get("training").map(|s| s.trim().to_lowercase()) {
                None => Mode::Train,
                Some(s) if s == "true" || s == "1" => Mode::Train,
                Some(s) if s == "false" || s == "0" => Mode::Eval,
                Some(s) => return ferr(path, format!("metadata `training` = {s:?} must be true or false")),
            };
            OpCase::BatchNorm2d {
                x: shape("x")?,
                eps: num("eps")?.unwrap_or(1e-5) as f32,
                momentum: num("momentum")?.unwrap_or(0.1) as f32,
                mode,
                offset: 0.0,
            }
        }
        "leaky_relu" => OpCase::LeakyRelu { x: shape("x")?, slope: num("negative_slope")?.unwrap_or(0.01) as f32 },
        "linear" => {
            let (x, weight) = (shape("x")?, shape("weight")?);
            if x.len() != 2 || weight.len() != 2 {
                return ferr(path, format!("linear needs x [N, in] and weight [out, in], got {x:?} and {weight:?}"));
            }
            OpCase::Linear { x, weight, bias: tensors.contains_key("bias") }
        }
        other => {
            return ferr(
                path,
                format!("op {other:?} is not one of conv2d, conv_transpose2d, batch_norm2d, leaky_relu, linear"),
            )
        }
    };
    let x = data("x").unwrap_or_default();
    let inputs = Inputs {
        grad_y: data("grad_y").unwrap_or_else(|| vec![0.0; tensors.get("y").map_or(x.len(), |t| t.1.len())]),
        x,
        weight: data("weight").unwrap_or_default(),
        bias: data("bias"),
        running_mean: data("running_mean").unwrap_or_default(),
        running_var: data("running_var").unwrap_or_default(),
        target: Vec::new(),
    };
    if matches!(op, OpCase::BatchNorm2d { .. }) {
        for t in ["weight", "bias", "running_mean", "running_var"] {
            shape(t)?;
        }
    }
    let expected: Vec<(&'static str, Vec<f32>)> = EXPECTED.iter().filter_map(|&t| data(t).map(|v| (t, v))).collect();
    if expected.is_empty() {
        return ferr(path, format!("no expected tensors (any of {EXPECTED:?})"));
    }
    if !tensors.contains_key("grad_y") && expected.iter().any(|(t, _)| t.starts_with("grad_")) {
        return ferr(path, "expected gradients need the upstream gradient tensor `grad_y`");
    }
    Ok(GoldenCase { name, path: path.to_path_buf(), op, inputs, expected })
}
