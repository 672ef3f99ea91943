//! Shared test helpers: GPU availability (loud skip, or failure under
//! `LOOPGAN_REQUIRE_GPU=1`) and assertions that report the worst element.

#![allow(dead_code)]

use loopgan::audit::{self, cases::OpCase, compare::widen, Comparison, Row, Tol};
use loopgan::Backend;

/// A tiny grey model (1×16×32, base 4, F 8, no place head) for tests that run whole networks.
pub const TINY_GREY: loopgan::nn::model::ModelConfig = loopgan::nn::model::ModelConfig {
    image_channels: 1,
    image_height: 16,
    image_width: 32,
    base_channels: 4,
    feature_dim: 8,
    place_dim: 0,
    place_layer: 4,
    place_pool: false,
};

/// Whether the GPU backend can run. Without an adapter this prints a loud skip,
/// or panics when `LOOPGAN_REQUIRE_GPU=1` (CI sets it).
pub fn gpu_available() -> bool {
    match loopgan::gpu::context() {
        Ok(_) => true,
        Err(e) => {
            if std::env::var("LOOPGAN_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("LOOPGAN_REQUIRE_GPU=1 but the GPU backend is unavailable: {e}");
            }
            eprintln!("\n*** SKIPPED: no GPU adapter ({e}); set LOOPGAN_REQUIRE_GPU=1 to make this a failure ***\n");
            false
        }
    }
}

/// Makes every output the CPU backend draws from its buffer pool start as NaN (see
/// `loopgan::cpu::pool::set_poison`), so an op that reads an output before writing it fails
/// the test instead of passing on a stale value. Process-wide, and harmless to the other
/// tests of the binary: a correct op overwrites the NaNs.
pub fn poison_pool() {
    loopgan::cpu::pool::set_poison(true);
}

/// Panics listing every failed row (with its worst element) if any failed.
pub fn assert_rows(rows: &[Row]) {
    assert!(!rows.is_empty(), "no rows were checked");
    let failed: Vec<String> = rows
        .iter()
        .filter(|r| !r.pass())
        .map(|r| match (&r.cmp, &r.error) {
            (Some(c), _) => format!("{} [{}] {} on {} vs {}: {c}", r.case, r.shape, r.tensor, r.backend, r.reference),
            (None, e) => format!("{} [{}] on {}: error {}", r.case, r.shape, r.backend, e.as_deref().unwrap_or("?")),
        })
        .collect();
    assert!(failed.is_empty(), "{} of {} checks failed:\n{}", failed.len(), rows.len(), failed.join("\n"));
}

/// `got` against the reference `want` by `audit::compare`'s rule: the bound
/// `atol + rtol·max |want|` comes from the reference alone, any NaN or ±inf on either side
/// fails, and so do lengths that differ.
pub fn close(got: &[f32], want: &[f32], tol: Tol) -> Comparison {
    audit::compare(&widen(got), &widen(want), tol)
}

/// Panics, naming `what` and the worst element, unless [`close`] passes.
pub fn assert_close(what: &str, got: &[f32], want: &[f32], tol: Tol) {
    let c = close(got, want, tol);
    assert!(c.pass, "{what}: {c}");
}

/// Runs `cases` on `backend` against its reference (GPU vs CPU, CPU vs direct f64).
pub fn check_cases(cases: &[(String, OpCase)], backend: Backend) -> Vec<Row> {
    cases
        .iter()
        .enumerate()
        .flat_map(|(i, (name, case))| audit::check_case(name, case, 7 + i as u64, backend))
        .collect()
}

/// The model-shape and awkward cases of one op (`conv2d`, `conv_transpose2d`, …) at `batch`.
pub fn cases_of(op: &str, batch: usize) -> Vec<(String, OpCase)> {
    audit::kernel_cases(batch).into_iter().filter(|(_, c)| c.op_name() == op).collect()
}

/// Runs the `loopgan` binary with `args` and waits for it.
pub fn loopgan(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_loopgan")).args(args).output().unwrap()
}

/// A finished command's stdout and stderr together, for assertion messages.
pub fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// A failure with exit code 1 (an error, not a crash) whose output contains every one of `want`.
pub fn assert_refused(o: &std::process::Output, want: &[&str]) {
    let t = text(o);
    assert_eq!(o.status.code(), Some(1), "expected a refusal (exit 1), got {:?}: {t}", o.status);
    for w in want {
        assert!(t.contains(w), "the message lacks {w:?}: {t}");
    }
}

/// Batch norm + leaky ReLU on `backend` for x of `shape` (deterministic values with a mean
/// of 3, γ around 1, β around 0.1, upstream gradient in ±1), fused
/// (`ops::batch_norm2d_act`) or as the two ops in turn. Returns, on the host: y, dx, dγ,
/// dβ, the new running mean and variance.
pub fn bn_act(backend: Backend, shape: &[usize], slope: f32, mode: loopgan::shape::Mode, fused: bool) -> Vec<Vec<f32>> {
    use loopgan::{ops, Tensor};
    let n: usize = shape.iter().product();
    let c = shape[1];
    let vals = |len: usize, seed: usize, scale: f32, offset: f32| -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed * 104729) % 997) as f32 / 997.0 * 2.0 * scale - scale + offset).collect()
    };
    let t = |v: Vec<f32>, s: &[usize]| Tensor::new(s, v, backend).unwrap();
    let x = t(vals(n, 1, 2.0, 3.0), shape);
    let dy = t(vals(n, 2, 1.0, 0.0), shape);
    let gamma = t(vals(c, 3, 0.3, 1.0), &[c]);
    let beta = t(vals(c, 4, 0.5, 0.1), &[c]);
    let mut rm = t(vals(c, 5, 0.5, 0.0), &[c]);
    let mut rv = t(vals(c, 6, 0.5, 1.0), &[c]);
    let p = loopgan::shape::BatchNorm2d::default();
    let (y, g) = if fused {
        let (y, saved) = ops::batch_norm2d_act(&x, &gamma, &beta, &mut rm, &mut rv, &p, mode, slope).unwrap();
        let g = ops::batch_norm2d_act_backward(&x, &y, &dy, &gamma, &saved, mode, slope).unwrap();
        (y, g)
    } else {
        let (h, saved) = ops::batch_norm2d(&x, &gamma, &beta, &mut rm, &mut rv, &p, mode).unwrap();
        let y = ops::leaky_relu(&h, slope).unwrap();
        let dh = ops::leaky_relu_backward(&h, &dy, slope).unwrap();
        (y, ops::batch_norm2d_backward(&x, &dh, &gamma, &saved, mode).unwrap())
    };
    [&y, &g.x, &g.weight, &g.bias, &rm, &rv].iter().map(|t| t.to_vec().unwrap()).collect()
}

/// The shapes and settings the fused batch norm + activation is checked at: awkward sizes,
/// batch 1, ReLU and leaky ReLU, train and eval.
pub const BN_ACT_CASES: [(&[usize], f32, loopgan::shape::Mode); 4] = [
    (&[3, 5, 7, 9], 0.2, loopgan::shape::Mode::Train),
    (&[1, 4, 1, 3], 0.0, loopgan::shape::Mode::Train),
    (&[2, 3, 4, 4], 0.2, loopgan::shape::Mode::Eval),
    (&[16, 8, 8, 8], 0.0, loopgan::shape::Mode::Train),
];

/// `∂f/∂x_i ≈ (f(x + h·e_i) − f(x − h·e_i)) / 2h` for every i, in f64.
pub fn central_differences(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut p = x.to_vec();
    (0..x.len())
        .map(|i| {
            p[i] = x[i] + h;
            let up = f(&p);
            p[i] = x[i] - h;
            let down = f(&p);
            p[i] = x[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

/// The CPU backend's and the direct loops' grad_x of `case` against central differences
/// of the direct f64 forward (`Σ y·dy`).
pub fn check_contrastive_gradients(c: loopgan::audit::cases::ContrastiveCase, h: f64) {
    use loopgan::audit::{compare, contrastive, eval};
    let case = OpCase::Contrastive(c.clone());
    let inputs = loopgan::audit::cases::make_inputs(&case, 42).unwrap();
    let (x, dy) = (widen(&inputs.x), widen(&inputs.grad_y));
    let fd = central_differences(&x, h, |x| {
        contrastive::direct_forward(&c, x).unwrap().iter().zip(&dy).map(|(a, b)| a * b).sum()
    });
    let cpu = eval::on_backend(&case, &inputs, Backend::Cpu).unwrap();
    let exact = eval::direct(&case, &inputs).unwrap();
    let grad_x = |outs: &[(&str, Vec<f64>)]| -> Vec<f64> {
        let found: Vec<&Vec<f64>> = outs.iter().filter(|(n, _)| *n == "grad_x").map(|(_, v)| v).collect();
        assert_eq!(found.len(), 1, "{}: grad_x given {} times", case.describe(), found.len());
        found[0].clone()
    };
    let cpu: Vec<(&str, Vec<f64>)> = cpu.iter().map(|(n, v)| (*n, widen(v))).collect();
    let c1 = compare(&grad_x(&cpu), &fd, Tol::new(1e-5, 1e-4));
    assert!(c1.pass, "{}: CPU backend vs finite differences: {c1}", case.describe());
    let c2 = compare(&grad_x(&exact), &fd, Tol::new(1e-9, 1e-7));
    assert!(c2.pass, "{}: direct loops vs finite differences: {c2}", case.describe());
    assert!(c2.max_abs_expected > 1e-3, "{}: gradient is trivially small", case.describe());
}

/// The header of a safetensors file as JSON, and the data after it (for tests that edit files).
pub fn split_safetensors(b: &[u8]) -> (serde_json::Map<String, serde_json::Value>, Vec<u8>) {
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    (serde_json::from_slice(&b[8..8 + n]).unwrap(), b[8 + n..].to_vec())
}

/// A safetensors file of `header` and `data`, the header padded with spaces to 8 bytes.
pub fn join_safetensors(header: &serde_json::Map<String, serde_json::Value>, data: &[u8]) -> Vec<u8> {
    let mut h = serde_json::to_vec(header).unwrap();
    h.resize(h.len().next_multiple_of(8), b' ');
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}
