//! Every kernel of the model at its shapes, through the public [`crate::ops`]
//! functions, and the CPU backend's sgemm at 1024³ as the BLAS-class reference.
//!
//! Rates: GFLOP/s counts 2 flops per multiply-add ([`ConvGeom::macs`] for convs,
//! `n·in·out` for linear); GB/s counts the bytes an op must move at least — each
//! input tensor read once and the output written once, f32 — so a kernel that
//! reads its input twice (two-pass batch-norm statistics) shows below the
//! device's bandwidth even when it runs at it.

use super::shapes::{KernelShape, Op};
use super::timing::median_seconds;
use crate::cpu::gemm::{sgemm_isa, Mat};
use crate::cpu::pool;
use crate::error::Result;
use crate::ops;
use crate::shape::{BatchNorm2d, Conv2d, ConvGeom, ConvTranspose2d, Mode};
use crate::tensor::{Backend, Tensor};
use serde::Serialize;

/// One kernel at one shape.
#[derive(Clone, Debug, Serialize)]
pub struct KernelTiming {
    /// The op and direction, after the `ops` function: `conv2d_forward`,
    /// `conv2d_grad_input`, `batch_norm2d_backward`, `linear_grad_weight`, `sgemm`, …
    pub name: String,
    /// Shapes and parameters, e.g. `x[16, 3, 64, 64] w[64, 3, 4, 4] s2 p1`.
    pub shape: String,
    /// The model's layers with this shape (`enc3`, `dec1 relu`, `fc1`; `reference` for sgemm).
    pub layers: Vec<String>,
    /// Median milliseconds of one call.
    pub ms: f64,
    /// Compute rate, for the GEMM-like ops (conv, linear, sgemm); `None` for the memory-bound ones.
    pub gflops: Option<f64>,
    /// Memory rate, for batch norm, leaky ReLU and linear; `None` for convs and sgemm.
    pub gbps: Option<f64>,
}

/// Deterministic values uniform in ±`scale`, with signs as unpredictable as a real
/// activation's: a kernel that branches on the sign pays here what it pays in training (a
/// period-1013 pattern let the branch predictor hide a 7× slower leaky-ReLU backward).
fn values(n: usize, scale: f32) -> Vec<f32> {
    let mut v = vec![0.0; n];
    fill_values(&mut v, scale);
    v
}

/// Overwrites `v` with [`values`]`(v.len(), scale)`.
fn fill_values(v: &mut [f32], scale: f32) {
    for (i, v) in v.iter_mut().enumerate() {
        // splitmix64's finaliser: a well-mixed 64-bit hash of the index
        let mut z = (i as u64).wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        *v = ((z >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * scale;
    }
}

fn tensor(shape: &[usize], scale: f32, backend: Backend) -> Result<Tensor> {
    Tensor::new(shape, values(shape.iter().product(), scale), backend)
}

struct Timer<'a> {
    backend: Backend,
    reps: usize,
    shape: String,
    layers: &'a [String],
    out: Vec<KernelTiming>,
}

impl Timer<'_> {
    /// Times `f` as `name`; `flops` and `bytes` (when given) turn its time into rates.
    fn time(
        &mut self,
        name: &str,
        flops: Option<f64>,
        bytes: Option<f64>,
        f: impl FnMut() -> Result<()>,
    ) -> Result<()> {
        let s = median_seconds(self.backend, self.reps, f)?;
        self.out.push(KernelTiming {
            name: name.into(),
            shape: self.shape.clone(),
            layers: self.layers.to_vec(),
            ms: s * 1e3,
            gflops: flops.map(|f| f / s / 1e9),
            gbps: bytes.map(|b| b / s / 1e9),
        });
        Ok(())
    }
}

fn f32_bytes(counts: &[usize]) -> Option<f64> {
    Some(counts.iter().sum::<usize>() as f64 * 4.0)
}

/// Times one op shape in each of its directions.
pub fn time_shape(k: &KernelShape, backend: Backend, reps: usize) -> Result<Vec<KernelTiming>> {
    let mut t = Timer { backend, reps, shape: k.op.describe(), layers: &k.layers, out: Vec::new() };
    match &k.op {
        Op::Conv2d { x, weight } => {
            let p = Conv2d::new(2, 1);
            let g = ConvGeom::conv2d(x, weight, None, &p)?;
            let flops = Some(2.0 * g.macs() as f64);
            let (xt, wt) = (tensor(x, 1.0, backend)?, tensor(weight, 0.05, backend)?);
            let dy = tensor(&g.out_shape(), 0.1, backend)?;
            t.time("conv2d_forward", flops, None, || ops::conv2d(&xt, &wt, None, &p).map(drop))?;
            t.time("conv2d_grad_input", flops, None, || ops::conv2d_grad_input(x, &wt, &dy, &p).map(drop))?;
            t.time("conv2d_grad_weight", flops, None, || ops::conv2d_grad_weight(&xt, &dy, weight, &p).map(drop))?;
        }
        Op::ConvTranspose2d { x, weight, bias } => {
            let p = ConvTranspose2d::new(2, 1, 0);
            let bias_shape = [weight[1]];
            let g = ConvGeom::conv_transpose2d(x, weight, bias.then_some(&bias_shape[..]), &p)?;
            let flops = Some(2.0 * g.macs() as f64);
            let (xt, wt) = (tensor(x, 1.0, backend)?, tensor(weight, 0.05, backend)?);
            let b = if *bias { Some(tensor(&bias_shape, 0.1, backend)?) } else { None };
            let dy = tensor(&g.image_shape(), 0.1, backend)?;
            t.time("conv_transpose2d_forward", flops, None, || {
                ops::conv_transpose2d(&xt, &wt, b.as_ref(), &p).map(drop)
            })?;
            t.time("conv_transpose2d_grad_input", flops, None, || {
                ops::conv_transpose2d_grad_input(x, &wt, &dy, &p).map(drop)
            })?;
            t.time("conv_transpose2d_grad_weight", flops, None, || {
                ops::conv_transpose2d_grad_weight(&xt, &dy, weight, &p).map(drop)
            })?;
        }
        Op::BatchNorm2d { x } => {
            let c = [x[1]];
            let numel: usize = x.iter().product();
            let xt = tensor(x, 1.0, backend)?;
            let dy = tensor(x, 0.1, backend)?;
            let gamma = Tensor::new(&c, vec![1.0; c[0]], backend)?;
            let beta = Tensor::zeros(&c, backend)?;
            let mut rm = Tensor::zeros(&c, backend)?;
            let mut rv = Tensor::new(&c, vec![1.0; c[0]], backend)?;
            let p = BatchNorm2d::default();
            let (_, saved) = ops::batch_norm2d(&xt, &gamma, &beta, &mut rm, &mut rv, &p, Mode::Train)?;
            t.time("batch_norm2d_forward", None, f32_bytes(&[numel, numel]), || {
                ops::batch_norm2d(&xt, &gamma, &beta, &mut rm, &mut rv, &p, Mode::Train).map(drop)
            })?;
            t.time("batch_norm2d_backward", None, f32_bytes(&[numel; 3]), || {
                ops::batch_norm2d_backward(&xt, &dy, &gamma, &saved, Mode::Train).map(drop)
            })?;
        }
        Op::LeakyRelu { x } => {
            let numel: usize = x.iter().product();
            let (xt, dy) = (tensor(x, 1.0, backend)?, tensor(x, 0.1, backend)?);
            t.time("leaky_relu_forward", None, f32_bytes(&[numel, numel]), || ops::leaky_relu(&xt, 0.2).map(drop))?;
            t.time("leaky_relu_backward", None, f32_bytes(&[numel; 3]), || {
                ops::leaky_relu_backward(&xt, &dy, 0.2).map(drop)
            })?;
        }
        Op::Linear { n, inputs, outputs } => {
            let (n, i, o) = (*n, *inputs, *outputs);
            let flops = Some(2.0 * (n * i * o) as f64);
            // each direction reads two of (x, weight, dy) and writes the third's shape
            let bytes = f32_bytes(&[n * i, o * i, n * o]);
            let xt = tensor(&[n, i], 1.0, backend)?;
            let wt = tensor(&[o, i], 0.02, backend)?;
            let b = tensor(&[o], 0.1, backend)?;
            let dy = tensor(&[n, o], 0.1, backend)?;
            t.time("linear_forward", flops, bytes, || ops::linear(&xt, &wt, Some(&b)).map(drop))?;
            t.time("linear_grad_input", flops, bytes, || ops::linear_grad_input(&dy, &wt).map(drop))?;
            t.time("linear_grad_weight", flops, bytes, || ops::linear_grad_weight(&dy, &xt).map(drop))?;
        }
    }
    Ok(t.out)
}

/// Side of the square sgemm reference.
pub const SGEMM_SIZE: usize = 1024;

/// The CPU backend's sgemm wrapper ([`crate::cpu::gemm::sgemm`]) on `SGEMM_SIZE`³ with all
/// rayon threads: the rate the conv GEMMs can be compared with in the same run.
pub fn time_sgemm(reps: usize) -> Result<KernelTiming> {
    time_sgemm_isa(crate::cpu::gemm::active_isa(), reps)
}

/// sgemm calls per [`sgemm_now_gflops`] reading.
pub const PROBE_CALLS: usize = 3;

/// GFLOP/s of sgemm `SGEMM_SIZE`³ with all rayon threads on the active path, timed right
/// now: the best of [`PROBE_CALLS`] calls (a few milliseconds each), the reference as fast as
/// the machine is at this moment. The operands come from the CPU backend's buffer pool and
/// go back to it, so readings between training steps add nothing to the steps' memory.
pub fn sgemm_now_gflops() -> f64 {
    let n = SGEMM_SIZE;
    let (mut a, mut b, mut c) = (pool::take(n * n), pool::take(n * n), pool::take(n * n));
    fill_values(&mut a, 1.0);
    fill_values(&mut b, 0.5);
    let threads = rayon::current_num_threads();
    let isa = crate::cpu::gemm::active_isa();
    let mut best = f64::INFINITY;
    for _ in 0..PROBE_CALLS {
        let t = std::time::Instant::now();
        sgemm_isa(isa, (n, n, n), Mat::n(&a), Mat::n(&b), &mut c, false, threads);
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    [a, b, c].into_iter().for_each(pool::recycle);
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// [`time_sgemm`] on the sgemm path `isa` (which this CPU must have).
pub fn time_sgemm_isa(isa: crate::cpu::gemm::Isa, reps: usize) -> Result<KernelTiming> {
    let n = SGEMM_SIZE;
    let (a, b) = (values(n * n, 1.0), values(n * n, 0.5));
    let mut c = vec![0.0f32; n * n];
    let threads = rayon::current_num_threads();
    let s = median_seconds(Backend::Cpu, reps, || {
        sgemm_isa(isa, (n, n, n), Mat::n(&a), Mat::n(&b), &mut c, false, threads);
        Ok(())
    })?;
    std::hint::black_box(&c);
    Ok(KernelTiming {
        name: "sgemm".into(),
        shape: format!("{n}x{n}x{n} (m x n x k), {threads} threads, {}", isa.describe()),
        layers: vec!["reference".into()],
        ms: s * 1e3,
        gflops: Some(2.0 * (n * n * n) as f64 / s / 1e9),
        gbps: None,
    })
}
