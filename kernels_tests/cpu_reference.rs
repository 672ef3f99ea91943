//! The CPU reference against the direct f64 loops, and every backward pass
//! against central finite differences in f64.
//!
//! Finite differences: for L(θ) = Σ y(θ)·dy with the direct f64 forward,
//! ∂L/∂θᵢ ≈ (L(θ + h·eᵢ) − L(θ − h·eᵢ)) / 2h. Both the CPU backend's f32 gradients
//! and the direct f64 gradients must match it: max|err| ≤ 1e-5 + 1e-4·max|fd|
//! (f32 results) or 1e-7·max|fd| + 1e-9 (f64 results).

mod common;

use common::{assert_rows, check_cases};
use loopgan::audit::cases::{conv, convt, make_inputs, Inputs, OpCase, ReduceKind, Unary};
use loopgan::audit::{compare, compare::widen, eval, Tol};
use loopgan::cpu::direct;
use loopgan::shape::{BnGeom, ConvGeom, Mode};
use loopgan::Backend;

#[test]
fn cpu_matches_direct_loops_at_model_and_awkward_shapes() {
    common::poison_pool();
    assert_rows(&check_cases(&loopgan::audit::kernel_cases(1), Backend::Cpu));
}

/// The forward loss Σ y·dy through the direct f64 loops, for one perturbable parameter.
#[derive(Clone, Copy, Debug)]
enum Param {
    X,
    Weight,
    Bias,
}

fn loss(case: &OpCase, inp: &Inputs64) -> f64 {
    let y = match case {
        OpCase::Conv2d { x, weight, p, .. } => {
            let g = ConvGeom::conv2d(x, weight, None, p).unwrap();
            direct::conv_forward(&g, &inp.x, &inp.weight, inp.bias.as_deref())
        }
        OpCase::ConvTranspose2d { x, weight, p, .. } => {
            let g = ConvGeom::conv_transpose2d(x, weight, None, p).unwrap();
            direct::conv_backward_data(&g, &inp.x, &inp.weight, inp.bias.as_deref())
        }
        OpCase::BatchNorm2d { x, eps, momentum, mode, .. } => {
            let g = BnGeom::new(x, &[], *mode).unwrap();
            let beta = inp.bias.clone().unwrap();
            direct::batch_norm(&g, &inp.x, &inp.weight, &beta, &inp.rm, &inp.rv, *eps as f64, *momentum as f64, *mode).y
        }
        OpCase::LeakyRelu { slope, .. } => direct::leaky_relu(&inp.x, *slope as f64),
        OpCase::Linear { x, weight, .. } => {
            direct::linear(&inp.x, &inp.weight, inp.bias.as_deref(), x[0], x[1], weight[0])
        }
        OpCase::Unary { f: Unary::Tanh, .. } => inp.x.iter().map(|v| v.tanh()).collect(),
        OpCase::Unary { f: Unary::Sigmoid, .. } => inp.x.iter().map(|&v| direct::sigmoid(v)).collect(),
        OpCase::Reduce { f, .. } => vec![match f {
            ReduceKind::Sum => inp.x.iter().sum(),
            ReduceKind::Mean => inp.x.iter().sum::<f64>() / inp.x.len() as f64,
            ReduceKind::Mse => direct::mse(&inp.x, &inp.target, 1.0).0,
            ReduceKind::BceWithLogits => direct::bce_with_logits(&inp.x, &inp.target, 1.0).0,
            ReduceKind::L1 => loopgan::cpu::direct_image::l1(&inp.x, &inp.target, 1.0).0,
        }],
        OpCase::Optimizer { .. } => unreachable!("optimizers have no gradient"),
        OpCase::Image(c) => loopgan::audit::image::direct_forward(c, &inp.x),
        OpCase::Contrastive(c) => loopgan::audit::contrastive::direct_forward(c, &inp.x).unwrap(),
    };
    y.iter().zip(&inp.dy).map(|(a, b)| a * b).sum()
}

#[derive(Clone)]
struct Inputs64 {
    x: Vec<f64>,
    weight: Vec<f64>,
    bias: Option<Vec<f64>>,
    rm: Vec<f64>,
    rv: Vec<f64>,
    dy: Vec<f64>,
    target: Vec<f64>,
}

fn widen_inputs(i: &Inputs) -> Inputs64 {
    Inputs64 {
        x: widen(&i.x),
        weight: widen(&i.weight),
        bias: i.bias.as_deref().map(widen),
        rm: widen(&i.running_mean),
        rv: widen(&i.running_var),
        dy: widen(&i.grad_y),
        target: widen(&i.target),
    }
}

fn finite_difference(case: &OpCase, base: &Inputs64, which: Param, h: f64) -> Vec<f64> {
    let len = match which {
        Param::X => base.x.len(),
        Param::Weight => base.weight.len(),
        Param::Bias => base.bias.as_ref().map_or(0, |b| b.len()),
    };
    (0..len)
        .map(|i| {
            let at = |d: f64| {
                let mut p = base.clone();
                match which {
                    Param::X => p.x[i] += d,
                    Param::Weight => p.weight[i] += d,
                    Param::Bias => p.bias.as_mut().unwrap()[i] += d,
                }
                loss(case, &p)
            };
            (at(h) - at(-h)) / (2.0 * h)
        })
        .collect()
}

/// Checks the CPU backend's and the direct loops' gradients of `case` against finite differences.
fn check_gradients(case: OpCase, h: f64) {
    let inputs = make_inputs(&case, 42).unwrap();
    let base = widen_inputs(&inputs);
    let cpu = eval::on_backend(&case, &inputs, Backend::Cpu).unwrap();
    let exact = eval::direct(&case, &inputs).unwrap();
    let mut params = vec![(Param::X, "grad_x")];
    if !base.weight.is_empty() {
        params.push((Param::Weight, "grad_weight"));
    }
    if base.bias.is_some() {
        params.push((Param::Bias, "grad_bias"));
    }
    for (which, name) in params {
        let fd = finite_difference(&case, &base, which, h);
        let got = &cpu.iter().find(|(n, _)| *n == name).unwrap().1;
        let c = compare(&widen(got), &fd, Tol::new(1e-5, 1e-4));
        assert!(c.pass, "{} {name}: CPU backend vs finite differences: {c}", case.describe());
        let want = &exact.iter().find(|(n, _)| *n == name).unwrap().1;
        let c = compare(want, &fd, Tol::new(1e-9, 1e-7));
        assert!(c.pass, "{} {name}: direct loops vs finite differences: {c}", case.describe());
        assert!(c.max_abs_expected > 1e-3, "{} {name}: gradient is trivially small", case.describe());
    }
}

#[test]
fn conv2d_gradients_match_finite_differences() {
    common::poison_pool();
    check_gradients(conv([2, 3, 5, 6], 4, 3, 2, 1, true), 1e-4);
    check_gradients(conv([1, 2, 7, 7], 3, 4, 2, 1, false), 1e-4);
    check_gradients(conv([2, 2, 5, 5], 3, 3, 2, 0, true), 1e-4);
    check_gradients(conv([3, 4, 1, 1], 2, 1, 1, 0, true), 1e-4);
}

#[test]
fn conv_transpose2d_gradients_match_finite_differences() {
    common::poison_pool();
    check_gradients(convt([2, 3, 3, 4], 2, 4, 2, 1, 0, true), 1e-4);
    check_gradients(convt([1, 2, 3, 3], 3, 3, 2, 0, 1, false), 1e-4);
    check_gradients(convt([2, 3, 2, 3], 2, 3, 1, 1, 0, true), 1e-4);
}

#[test]
fn batch_norm2d_gradients_match_finite_differences() {
    common::poison_pool();
    let bn = |x: Vec<usize>, mode, offset| OpCase::BatchNorm2d { x, eps: 1e-5, momentum: 0.1, mode, offset };
    check_gradients(bn(vec![3, 2, 3, 4], Mode::Train, 0.0), 1e-5);
    check_gradients(bn(vec![1, 3, 2, 5], Mode::Train, 0.0), 1e-5);
    check_gradients(bn(vec![2, 3, 3, 3], Mode::Eval, 0.0), 1e-5);
    // a large mean: the variance must survive it
    check_gradients(bn(vec![2, 2, 3, 3], Mode::Train, 1000.0), 1e-4);
}

#[test]
fn linear_gradients_match_finite_differences() {
    common::poison_pool();
    check_gradients(OpCase::Linear { x: vec![3, 7], weight: vec![4, 7], bias: true }, 1e-4);
    check_gradients(OpCase::Linear { x: vec![1, 5], weight: vec![2, 5], bias: false }, 1e-4);
}

#[test]
fn elementwise_and_loss_gradients_match_finite_differences() {
    common::poison_pool();
    for f in [Unary::Tanh, Unary::Sigmoid] {
        check_gradients(OpCase::Unary { x: vec![2, 3, 5], f }, 1e-5);
    }
    for f in [ReduceKind::Sum, ReduceKind::Mean, ReduceKind::Mse, ReduceKind::BceWithLogits] {
        check_gradients(OpCase::Reduce { x: vec![3, 11], f }, 1e-5);
    }
}

#[test]
fn leaky_relu_gradients_match_finite_differences_away_from_zero() {
    common::poison_pool();
    for slope in [0.2f32, 0.0] {
        let case = OpCase::LeakyRelu { x: vec![2, 3, 4, 5], slope };
        let mut inputs = make_inputs(&case, 3).unwrap();
        // keep every point ≥ 1e-3 from the kink so h = 1e-4 never straddles it
        inputs.x.iter_mut().for_each(|v| *v = if v.abs() < 1e-3 { 0.5 } else { *v });
        let base = widen_inputs(&inputs);
        let fd = finite_difference(&case, &base, Param::X, 1e-4);
        let got = &eval::on_backend(&case, &inputs, Backend::Cpu).unwrap()[1].1;
        let c = compare(&widen(got), &fd, Tol::new(1e-6, 1e-5));
        assert!(c.pass, "slope {slope}: {c}");
    }
}

#[test]
fn leaky_relu_derivative_at_zero_is_the_slope() {
    common::poison_pool();
    let x = loopgan::Tensor::from_vec(&[3], vec![0.0, -0.0, 1.0]).unwrap();
    let dy = loopgan::Tensor::from_vec(&[3], vec![2.0, 2.0, 2.0]).unwrap();
    let dx = loopgan::ops::leaky_relu_backward(&x, &dy, 0.25).unwrap().to_vec().unwrap();
    assert_eq!(dx, vec![0.5, 0.5, 2.0]);
}

/// Batch norm with a mean of 1000: E[x²] − E[x]² would lose the variance; two passes keep it.
#[test]
fn batch_norm2d_large_mean_keeps_variance() {
    common::poison_pool();
    let n = 4 * 2 * 8 * 8;
    let xs: Vec<f32> = (0..n).map(|i| 1000.0 + ((i * 37) % 11) as f32 / 10.0 - 0.5).collect();
    let exact = direct::channel_stats(&BnGeom { n: 4, c: 2, hw: 64 }, &widen(&xs));
    let x = loopgan::Tensor::from_vec(&[4, 2, 8, 8], xs).unwrap();
    let ones = || loopgan::Tensor::from_vec(&[2], vec![1.0; 2]).unwrap();
    let (mut rm, mut rv) = (loopgan::Tensor::from_vec(&[2], vec![0.0; 2]).unwrap(), ones());
    let beta = loopgan::Tensor::from_vec(&[2], vec![0.0; 2]).unwrap();
    let p = loopgan::shape::BatchNorm2d { eps: 1e-5, momentum: 1.0 };
    loopgan::ops::batch_norm2d(&x, &ones(), &beta, &mut rm, &mut rv, &p, Mode::Train).unwrap();
    let rv = rv.to_vec().unwrap();
    for c in 0..2 {
        let unbiased = exact[c].1 * 256.0 / 255.0;
        assert!((rv[c] as f64 - unbiased).abs() < 1e-4 * unbiased, "channel {c}: var {} vs {unbiased}", rv[c]);
    }
}

#[test]
fn conv_results_do_not_depend_on_the_thread_count() {
    common::poison_pool();
    // 100 images of 3×19×13 (ten groups of images, the last short), stride 2, padding 0
    let g = ConvGeom::conv2d(&[100, 3, 19, 13], &[5, 3, 4, 3], None, &loopgan::shape::Conv2d::new(2, 0)).unwrap();
    let fill = |len: usize, seed: usize| -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed) % 101) as f32 / 50.0 - 1.0).collect()
    };
    let x = fill(g.n * g.c_in * g.h * g.w, 1);
    let w = fill(g.c_out * g.k(), 2);
    let dy = fill(g.n * g.c_out * g.ho * g.wo, 3);
    let run = || {
        (
            loopgan::cpu::conv::forward(&g, &x, &w, None),
            loopgan::cpu::conv::backward_data(&g, &dy, &w, None),
            loopgan::cpu::conv::backward_filter(&g, &x, &dy),
        )
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(run);
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(run);
    assert!(one.0 == three.0, "forward differs between 1 and 3 threads");
    assert!(one.1 == three.1, "backward-data differs between 1 and 3 threads");
    assert!(one.2 == three.2, "backward-filter differs between 1 and 3 threads");
    // and the grouped GEMMs still mean the textbook loops
    let (x64, w64, dy64) = (widen(&x), widen(&w), widen(&dy));
    let refs = [
        ("forward", widen(&one.0), direct::conv_forward(&g, &x64, &w64, None)),
        ("backward-data", widen(&one.1), direct::conv_backward_data(&g, &dy64, &w64, None)),
        ("backward-filter", widen(&one.2), direct::conv_backward_filter(&g, &x64, &dy64)),
    ];
    for (name, got, want) in refs {
        let c = compare::compare(&got, &want, Tol::new(1e-5, 1e-4));
        assert!(c.pass, "{name}: max |err| {} > bound {} at {}", c.max_abs_err, c.bound, c.worst_index);
    }
}

/// Batch norm (with and without the fused activation, train and eval) and the linear layer
/// give the same bits on 1 and 3 threads: their f64 sums and GEMMs run in an order fixed
/// by the shape. Planes of 37 values (not a multiple of the eight sum lanes), 5 images,
/// 6 channels; fc1-like small batch (k = 5 in the weight gradient).
#[test]
fn batch_norm_and_linear_results_do_not_depend_on_the_thread_count() {
    common::poison_pool();
    use loopgan::cpu::{batch_norm, linear};
    use loopgan::shape::BatchNorm2d;
    let fill = |len: usize, seed: usize| -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed) % 101) as f32 / 25.0 - 2.0).collect()
    };
    let g = BnGeom { n: 5, c: 6, hw: 37 };
    let len = g.n * g.c * g.hw;
    let (x, dy, y) = (fill(len, 1), fill(len, 2), fill(len, 3));
    let (gamma, beta) = (fill(g.c, 4), fill(g.c, 5));
    let p = BatchNorm2d { eps: 1e-5, momentum: 0.1 };
    let (n, i, o) = (5, 301, 70);
    let (lx, lw, lb, ldy) = (fill(n * i, 6), fill(o * i, 7), fill(o, 8), fill(n * o, 9));
    let run = || {
        let mut out = Vec::new();
        for mode in [Mode::Train, Mode::Eval] {
            for slope in [None, Some(0.2f32)] {
                let (mut rm, mut rv) = (fill(g.c, 10), fill(g.c, 11).iter().map(|v| v.abs() + 0.5).collect::<Vec<_>>());
                let (yf, saved) = batch_norm::forward(&g, &x, &mut rm, &mut rv, &p, mode, &gamma, &beta, slope);
                let act = slope.map(|a| (&y[..], a));
                let (dx, dg, db) = batch_norm::backward_act(&g, &x, &dy, act, &saved, &gamma, mode);
                out.push([yf, saved, rm, rv, dx, dg, db]);
            }
        }
        let lin = [
            linear::forward(&lx, &lw, Some(&lb), n, i, o),
            linear::grad_input(&ldy, &lw, n, i, o),
            linear::grad_weight(&ldy, &lx, n, i, o),
        ];
        (out, lin)
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(run);
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(run);
    let names = ["y", "saved", "running_mean", "running_var", "dx", "dgamma", "dbeta"];
    assert_eq!(one.0.len(), three.0.len());
    for (case, (a, b)) in one.0.iter().zip(&three.0).enumerate() {
        assert_eq!((a.len(), b.len()), (names.len(), names.len()), "batch norm case {case}: outputs");
        for (name, (a, b)) in names.iter().zip(a.iter().zip(b)) {
            assert_eq!(a.len(), b.len(), "batch norm case {case}: {name} lengths");
            let bad = a.iter().zip(b).position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(bad.is_none(), "batch norm case {case}: {name} differs between 1 and 3 threads at {bad:?}");
        }
    }
    assert_eq!((one.1.len(), three.1.len()), (3, 3));
    for (name, (a, b)) in ["forward", "grad_input", "grad_weight"].iter().zip(one.1.iter().zip(&three.1)) {
        assert!(a == b, "linear {name} differs between 1 and 3 threads");
    }
    // and the weight gradient is still x-weighted dy, summed over the batch
    let want = direct::matmul(&widen(&ldy), &widen(&lx), (o, i, n), true, false);
    let c = compare::compare(&widen(&one.1[2]), &want, Tol::new(1e-5, 1e-4));
    assert!(c.pass, "linear grad_weight: max |err| {} > bound {} at {}", c.max_abs_err, c.bound, c.worst_index);
}

/// Every sgemm path this CPU can run (scalar, AVX2+FMA, AVX-512F), forced one at a time,
/// against the f64 loops: awkward sizes (1, odd, not multiples of any register tile, a k
/// longer than one cache block), both operand layouts, accumulation, one and two threads.
#[test]
fn every_available_sgemm_path_matches_the_f64_loops() {
    common::poison_pool();
    use loopgan::cpu::gemm::{sgemm_isa, Isa, Mat};
    fn mat(d: &[f32], t: bool) -> Mat<'_> {
        if t {
            Mat::t(d)
        } else {
            Mat::n(d)
        }
    }
    let fill = |len: usize, seed: usize| -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed * 131) % 211) as f32 / 105.0 - 1.0).collect()
    };
    let shapes = [(1, 1, 1), (1, 37, 5), (19, 1, 33), (7, 5, 3), (33, 17, 65), (48, 64, 129), (97, 131, 600)];
    let paths = Isa::available();
    eprintln!("sgemm paths on this CPU: {:?}", paths);
    assert!(paths.contains(&Isa::Scalar));
    for &isa in &paths {
        for (si, &(m, n, k)) in shapes.iter().enumerate() {
            for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                let (a, b, c0) = (fill(m * k, si), fill(k * n, si + 7), fill(m * n, si + 13));
                let prod = direct::matmul(&widen(&a), &widen(&b), (m, n, k), ta, tb);
                for accumulate in [false, true] {
                    let want: Vec<f64> =
                        prod.iter().zip(&c0).map(|(p, &c)| p + if accumulate { c as f64 } else { 0.0 }).collect();
                    let mut results = Vec::new();
                    for threads in [1, 2] {
                        let mut c = c0.clone();
                        sgemm_isa(isa, (m, n, k), mat(&a, ta), mat(&b, tb), &mut c, accumulate, threads);
                        let cmp = compare::compare(&widen(&c), &want, Tol::new(1e-5, 1e-4));
                        assert!(
                            cmp.pass,
                            "{} path, {m}x{n}x{k} ta {ta} tb {tb} accumulate {accumulate} {threads} threads: \
                             max |err| {} > bound {} at {}",
                            isa.name(),
                            cmp.max_abs_err,
                            cmp.bound,
                            cmp.worst_index
                        );
                        results.push(c);
                    }
                    assert!(results[0] == results[1], "{} path, {m}x{n}x{k}: 1 and 2 threads differ", isa.name());
                }
            }
        }
    }
}

/// The whole CPU backend on each forced sgemm path (`LOOPGAN_SGEMM_ISA`) against the direct
/// f64 loops, through `loopgan audit --backend cpu` at every model and awkward shape.
#[test]
fn the_cpu_audit_passes_on_every_forced_sgemm_path() {
    common::poison_pool();
    use loopgan::cpu::gemm::Isa;
    for isa in Isa::available() {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_loopgan"))
            .args(["audit", "--backend", "cpu", "--batch", "1"])
            .env("LOOPGAN_SGEMM_ISA", isa.name())
            .output()
            .unwrap();
        let text = common::text(&out);
        assert!(out.status.success(), "audit on the {} path failed:\n{text}", isa.name());
        assert!(
            text.contains(&format!("sgemm path: {}", isa.describe())),
            "the audit must name its sgemm path:\n{text}"
        );
    }
}

/// The fused batch norm + leaky ReLU gives the same bits as batch norm then leaky ReLU
/// (tolerance 0), forward, backward and the running statistics.
#[test]
fn fused_batch_norm_activation_is_the_two_ops_bit_for_bit() {
    common::poison_pool();
    for (shape, slope, mode) in common::BN_ACT_CASES {
        let fused = common::bn_act(Backend::Cpu, shape, slope, mode, true);
        let two = common::bn_act(Backend::Cpu, shape, slope, mode, false);
        for (name, (a, b)) in
            ["y", "dx", "dgamma", "dbeta", "running_mean", "running_var"].iter().zip(fused.iter().zip(&two))
        {
            assert_eq!(a.len(), b.len(), "{shape:?} slope {slope} {mode:?}: {name} lengths");
            let bad = a.iter().zip(b).position(|(a, b)| a.to_bits() != b.to_bits());
            assert!(bad.is_none(), "{shape:?} slope {slope} {mode:?}: {name} differs at {bad:?}");
        }
    }
    let e = loopgan::ops::batch_norm2d_act_backward(
        &loopgan::Tensor::from_vec(&[1, 1, 1, 2], vec![0.0, 1.0]).unwrap(),
        &loopgan::Tensor::from_vec(&[1, 1, 1, 2], vec![0.0, 1.0]).unwrap(),
        &loopgan::Tensor::from_vec(&[1, 1, 1, 2], vec![0.0, 1.0]).unwrap(),
        &loopgan::Tensor::from_vec(&[1], vec![1.0]).unwrap(),
        &loopgan::ops::BnSaved(loopgan::Tensor::from_vec(&[2], vec![0.0, 1.0]).unwrap()),
        Mode::Train,
        -0.1,
    )
    .unwrap_err();
    assert!(e.to_string().contains("slope -0.1"), "{e}");
}
