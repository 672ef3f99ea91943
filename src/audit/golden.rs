//! Golden cases: `*.safetensors` files made by another framework (PyTorch, JAX, …), which
//! `loopgan audit --golden DIR` checks the kernels against.
//!
//! Metadata `op` (conv2d, conv_transpose2d, batch_norm2d, leaky_relu, linear) and the op's parameters as decimal strings; input tensors `x`,
//! `weight`, `bias`, `running_mean`, `running_var`, `grad_y`; expected tensors
//! `y`, `grad_x`, `grad_weight`, `grad_bias`, `new_running_mean`, `new_running_var`.
//!
//! Loading checks that the inputs fit the op (ranks, channels, the bias's and batch
//! norm's per-channel shapes, `grad_y` of the output's shape) and that every expected
//! tensor is one the op gives; the audit then compares each expected tensor's shape and
//! values with what the kernel gives ([`super::compare::compare_tensors`]).

use super::cases::{Inputs, OpCase};
use super::compare::Tol;
use crate::error::{Error, Result};
use crate::shape::{BnGeom, Conv2d, ConvGeom, ConvTranspose2d, Mode};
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
    /// The stored shape of each expected tensor (compared with the shape the kernel gives).
    pub expected_shapes: HashMap<&'static str, Vec<usize>>,
}

/// The largest integer parameter (stride, padding, …) a golden case may give.
pub const MAX_PARAM: usize = 1 << 16;

/// The most values an op's output may hold in a golden case (2^24, 64 MiB of f32).
pub const MAX_OUTPUT: usize = 1 << 24;

/// The shape `op` gives for output `tensor` (`y`, `grad_x`, …), or `None` when it gives no
/// such tensor (or its shapes do not fit).
pub fn output_shape(op: &OpCase, tensor: &str) -> Option<Vec<usize>> {
    match op {
        OpCase::Conv2d { x, weight, bias, p } => {
            let g = ConvGeom::conv2d(x, weight, None, p).ok()?;
            match tensor {
                "y" => Some(g.out_shape()),
                "grad_x" => Some(x.clone()),
                "grad_weight" => Some(weight.clone()),
                "grad_bias" if *bias => Some(vec![g.c_out]),
                _ => None,
            }
        }
        OpCase::ConvTranspose2d { x, weight, bias, p } => {
            let g = ConvGeom::conv_transpose2d(x, weight, None, p).ok()?;
            match tensor {
                "y" => Some(g.image_shape()),
                "grad_x" => Some(x.clone()),
                "grad_weight" => Some(weight.clone()),
                "grad_bias" if *bias => Some(vec![g.c_in]),
                _ => None,
            }
        }
        OpCase::BatchNorm2d { x, .. } => match tensor {
            "y" | "grad_x" => Some(x.clone()),
            "grad_weight" | "grad_bias" | "new_running_mean" | "new_running_var" => Some(vec![*x.get(1)?]),
            _ => None,
        },
        OpCase::LeakyRelu { x, .. } => matches!(tensor, "y" | "grad_x").then(|| x.clone()),
        OpCase::Linear { x, weight, bias } => match tensor {
            "y" => Some(vec![*x.first()?, *weight.first()?]),
            "grad_x" => Some(x.clone()),
            "grad_weight" => Some(weight.clone()),
            "grad_bias" if *bias => Some(vec![*weight.first()?]),
            _ => None,
        },
        _ => None,
    }
}

fn numel(shape: &[usize]) -> usize {
    shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).unwrap_or(usize::MAX)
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
            Some(v) if v >= 0.0 && v.fract() == 0.0 && v <= MAX_PARAM as f64 => Ok(v as usize),
            Some(v) => ferr(path, format!("metadata `{key}` = {v} must be a whole number from 0 to {MAX_PARAM}")),
        }
    };
    let float = |key: &str, default: f32| -> Result<f32> {
        match num(key)? {
            None => Ok(default),
            Some(v) if (v as f32).is_finite() => Ok(v as f32),
            Some(v) => ferr(path, format!("metadata `{key}` = {v} must be a finite number")),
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
                eps: float("eps", 1e-5)?,
                momentum: float("momentum", 0.1)?,
                mode,
                offset: 0.0,
            }
        }
        "leaky_relu" => OpCase::LeakyRelu { x: shape("x")?, slope: float("negative_slope", 0.01)? },
        "linear" => OpCase::Linear { x: shape("x")?, weight: shape("weight")?, bias: tensors.contains_key("bias") },
        other => {
            return ferr(
                path,
                format!("op {other:?} is not one of conv2d, conv_transpose2d, batch_norm2d, leaky_relu, linear"),
            )
        }
    };
    let shapes: HashMap<&str, &[usize]> = tensors.iter().map(|(k, v)| (k.as_str(), v.0.as_slice())).collect();
    let y_shape = check_fit(path, &op, &shapes)?;
    let inputs = Inputs {
        grad_y: data("grad_y").unwrap_or_else(|| vec![0.0; y_shape.as_deref().map_or(0, numel)]),
        x: data("x").unwrap_or_default(),
        weight: data("weight").unwrap_or_default(),
        bias: data("bias"),
        running_mean: data("running_mean").unwrap_or_default(),
        running_var: data("running_var").unwrap_or_default(),
        target: Vec::new(),
    };
    let expected: Vec<(&'static str, Vec<f32>)> = EXPECTED.iter().filter_map(|&t| data(t).map(|v| (t, v))).collect();
    if expected.is_empty() {
        return ferr(path, format!("no expected tensors (any of {EXPECTED:?})"));
    }
    if !tensors.contains_key("grad_y") && expected.iter().any(|(t, _)| t.starts_with("grad_")) {
        return ferr(path, "expected gradients need the upstream gradient tensor `grad_y`");
    }
    for (t, _) in &expected {
        if output_shape(&op, t).is_none() && y_shape.is_some() {
            let why = if t.ends_with("bias") { " (the case has no `bias`)" } else { "" };
            return ferr(path, format!("expected tensor `{t}` is not an output of {}{why}", op.op_name()));
        }
    }
    let expected_shapes = expected.iter().map(|(t, _)| (*t, tensors[*t].0.clone())).collect();
    Ok(GoldenCase { name, path: path.to_path_buf(), op, inputs, expected, expected_shapes })
}

/// Checks that the input tensors' shapes fit `op` (ranks, channels, the bias's and the
/// per-channel tensors' shapes, `grad_y` of the output's shape) and returns the output
/// `y`'s shape, or `None` when the op's parameters are unsupported (the audit then
/// reports the op's own error). `shapes`: every tensor of the file.
fn check_fit(path: &Path, op: &OpCase, shapes: &HashMap<&str, &[usize]>) -> Result<Option<Vec<usize>>> {
    let misfit = |t: &str, s: &[usize], want: String| -> Result<()> {
        ferr(path, format!("input `{t}` has shape {s:?}, but {} needs {want}", op.op_name()))
    };
    let rank = |t: &str, r: usize, want: &str| -> Result<()> {
        match shapes.get(t) {
            Some(s) if s.len() != r => misfit(t, s, want.into()),
            _ => Ok(()),
        }
    };
    let exact = |t: &str, want: &[usize]| -> Result<()> {
        match shapes.get(t) {
            Some(s) if *s != want => misfit(t, s, format!("{want:?}")),
            _ => Ok(()),
        }
    };
    let geom = |r: Result<ConvGeom>| -> Result<Option<ConvGeom>> {
        match r {
            Ok(g) => Ok(Some(g)),
            Err(Error::Unsupported { .. }) => Ok(None),
            Err(e) => ferr(path, format!("the inputs do not fit the op: {e}")),
        }
    };
    let y = match op {
        OpCase::Conv2d { x, weight, p, .. } => {
            rank("x", 4, "a 4-D [N, C_in, H, W]")?;
            rank("weight", 4, "a 4-D [C_out, C_in, kh, kw]")?;
            // grouped convolutions are refused as unsupported per case below, not at load
            if p.groups == 1 && weight[1] != x[1] {
                misfit("weight", weight, format!("[C_out, {}, kh, kw] for input `x` {x:?}", x[1]))?;
            }
            exact("bias", &[weight[0]])?;
            geom(ConvGeom::conv2d(x, weight, None, p))?.map(|g| g.out_shape())
        }
        OpCase::ConvTranspose2d { x, weight, p, .. } => {
            rank("x", 4, "a 4-D [N, C_in, H, W]")?;
            rank("weight", 4, "a 4-D [C_in, C_out, kh, kw]")?;
            if p.groups == 1 && weight[0] != x[1] {
                misfit("weight", weight, format!("[{}, C_out, kh, kw] for input `x` {x:?}", x[1]))?;
            }
            exact("bias", &[weight[1]])?;
            geom(ConvGeom::conv_transpose2d(x, weight, None, p))?.map(|g| g.image_shape())
        }
        OpCase::BatchNorm2d { x, mode, .. } => {
            rank("x", 4, "a 4-D [N, C, H, W]")?;
            for t in ["weight", "bias", "running_mean", "running_var"] {
                match shapes.get(t) {
                    None => return ferr(path, format!("missing input tensor `{t}`")),
                    Some(_) => exact(t, &[x[1]])?,
                }
            }
            BnGeom::new(x, &[], *mode).or_else(|e| ferr(path, format!("input `x` does not fit the op: {e}")))?;
            Some(x.clone())
        }
        OpCase::LeakyRelu { x, .. } => Some(x.clone()),
        OpCase::Linear { x, weight, .. } => {
            rank("x", 2, "a 2-D [N, in]")?;
            rank("weight", 2, "a 2-D [out, in]")?;
            if weight[1] != x[1] {
                misfit("weight", weight, format!("[out, {}] for input `x` {x:?}", x[1]))?;
            }
            if x.contains(&0) || weight.contains(&0) {
                return ferr(path, format!("inputs `x` {x:?} and `weight` {weight:?} must not be empty"));
            }
            exact("bias", &[weight[0]])?;
            Some(vec![x[0], weight[0]])
        }
        _ => None,
    };
    if let Some(y) = &y {
        if numel(y) > MAX_OUTPUT {
            return ferr(path, format!("the op's output {y:?} would hold more than {MAX_OUTPUT} values"));
        }
        exact("grad_y", y)?;
    }
    Ok(y)
}
