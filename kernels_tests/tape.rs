//! The tape end to end: small networks with every op mid-graph, their gradients
//! on the GPU against the CPU and on the CPU against central finite differences
//! of an f64 re-implementation; detach; backward into chosen parameters; Adam
//! against hand-computed values.
//!
//! Tolerances (max|err| ≤ atol + rtol·max|ref|): GPU vs CPU atol 1e-5, rtol 1e-3 (the
//! networks contain batch norm); CPU vs f64 finite differences atol 1e-5, rtol 1e-3.

mod common;

use common::gpu_available;
use loopgan::audit::{compare, compare::widen, Tol};
use loopgan::cpu::direct;
use loopgan::nn::optim::{Optimizer, OptimizerKind};
use loopgan::shape::{BatchNorm2d, BnGeom, Conv2d, ConvGeom, ConvTranspose2d, Mode};
use loopgan::tape::Param;
use loopgan::tape::Tape;
use loopgan::{Backend, Tensor};
use rand::{Rng, SeedableRng};

fn rand_vec(seed: u64, n: usize, scale: f32) -> Vec<f32> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0) * scale).collect()
}

/// A tiny network's parameters and inputs as plain values, so the same numbers
/// run through the tape on each backend and through the f64 reference.
#[derive(Clone)]
struct Net {
    /// (name, shape, values), in a fixed order.
    params: Vec<(&'static str, Vec<usize>, Vec<f32>)>,
    x: (Vec<usize>, Vec<f32>),
    target: Vec<f32>,
}

impl Net {
    fn get(&self, name: &str) -> &[f32] {
        &self.params.iter().find(|p| p.0 == name).unwrap().2
    }
}

/// Network A: u = convT(lrelu(bn(conv(x)))) + x; loss = mse(tanh(u), target).
/// x is used twice, so its gradient is a sum.
fn net_a() -> Net {
    let p = |name, shape: Vec<usize>, seed, scale| {
        let n = shape.iter().product();
        (name, shape, rand_vec(seed, n, scale))
    };
    let mut gamma = rand_vec(3, 4, 0.3);
    gamma.iter_mut().for_each(|g| *g += 1.0);
    Net {
        params: vec![
            p("conv.weight", vec![4, 3, 4, 4], 1, 0.3),
            ("bn.weight", vec![4], gamma),
            p("bn.bias", vec![4], 4, 0.3),
            p("convt.weight", vec![4, 3, 4, 4], 5, 0.3),
            p("convt.bias", vec![3], 6, 0.3),
        ],
        x: (vec![2, 3, 8, 8], rand_vec(7, 384, 1.0)),
        target: rand_vec(8, 384, 0.9),
    }
}

/// Network B: loss = bce(fc2(sigmoid(fc1(flatten(lrelu(conv(x)))))), 1) + 0.5·mean(fc1 output).
fn net_b() -> Net {
    let p = |name, shape: Vec<usize>, seed, scale| {
        let n = shape.iter().product();
        (name, shape, rand_vec(seed, n, scale))
    };
    Net {
        params: vec![
            p("conv.weight", vec![3, 2, 3, 3], 11, 0.4),
            p("fc1.weight", vec![5, 12], 12, 0.4),
            p("fc1.bias", vec![5], 13, 0.3),
            p("fc2.weight", vec![1, 5], 14, 0.8),
            p("fc2.bias", vec![1], 15, 0.3),
        ],
        x: (vec![3, 2, 6, 6], rand_vec(16, 216, 1.0)),
        target: vec![],
    }
}

const BN: BatchNorm2d = BatchNorm2d { eps: 1e-5, momentum: 0.1 };

/// Runs a network through the tape on `backend`; returns the loss and the gradients
/// of every parameter (in order) and of x.
fn tape_grads(net: &Net, which: char, backend: Backend) -> (f32, Vec<Vec<f32>>) {
    let params: Vec<Param> =
        net.params.iter().map(|(n, s, v)| Param::new(*n, Tensor::new(s, v.clone(), backend).unwrap())).collect();
    let mut tape = Tape::new(backend);
    let x = tape.input_with_grad(Tensor::new(&net.x.0, net.x.1.clone(), backend).unwrap());
    let v: Vec<_> = params.iter().map(|p| tape.param(p)).collect();
    let loss = match which {
        'a' => {
            let (mut rm, mut rv) =
                (Tensor::zeros(&[4], backend).unwrap(), Tensor::new(&[4], vec![1.0; 4], backend).unwrap());
            let h = tape.conv2d(x, v[0], None, Conv2d::new(2, 1)).unwrap();
            let h = tape.batch_norm2d(h, v[1], v[2], &mut rm, &mut rv, BN, Mode::Train).unwrap();
            let h = tape.leaky_relu(h, 0.2).unwrap();
            let u = tape.conv_transpose2d(h, v[3], Some(v[4]), ConvTranspose2d::new(2, 1, 0)).unwrap();
            let u = tape.add(u, x).unwrap();
            let y = tape.tanh(u).unwrap();
            let t = tape.input(Tensor::new(&net.x.0, net.target.clone(), backend).unwrap());
            tape.mse(y, t).unwrap()
        }
        _ => {
            let h = tape.conv2d(x, v[0], None, Conv2d::new(2, 0)).unwrap();
            let h = tape.leaky_relu(h, 0.2).unwrap();
            let h = tape.flatten(h).unwrap();
            let f = tape.linear(h, v[1], Some(v[2])).unwrap();
            let s = tape.sigmoid(f).unwrap();
            let logit = tape.linear(s, v[3], Some(v[4])).unwrap();
            let bce = tape.bce_with_logits(logit, 1.0).unwrap();
            let m = tape.mean(f).unwrap();
            let m = tape.scale(m, 0.5).unwrap();
            tape.add(bce, m).unwrap()
        }
    };
    let l = tape.item(loss).unwrap();
    tape.backward(loss).unwrap();
    let mut grads: Vec<Vec<f32>> = params
        .iter()
        .map(|p| p.borrow().grad.as_ref().expect("every parameter gets a gradient").to_vec().unwrap())
        .collect();
    grads.push(tape.grad(x).unwrap().to_vec().unwrap());
    (l, grads)
}

/// The same networks in f64 through the direct loops.
fn loss_f64(net: &Net, which: char) -> f64 {
    let w = |n: &str| widen(net.get(n));
    let x = widen(&net.x.1);
    match which {
        'a' => {
            let g = ConvGeom::conv2d(&net.x.0, &[4, 3, 4, 4], None, &Conv2d::new(2, 1)).unwrap();
            let h = direct::conv_forward(&g, &x, &w("conv.weight"), None);
            let bg = BnGeom { n: 2, c: 4, hw: 16 };
            let h = direct::batch_norm(
                &bg,
                &h,
                &w("bn.weight"),
                &w("bn.bias"),
                &[0.0; 4],
                &[1.0; 4],
                1e-5,
                0.1,
                Mode::Train,
            )
            .y;
            let h = direct::leaky_relu(&h, 0.2);
            let gt =
                ConvGeom::conv_transpose2d(&[2, 4, 4, 4], &[4, 3, 4, 4], None, &ConvTranspose2d::new(2, 1, 0)).unwrap();
            let u = direct::conv_backward_data(&gt, &h, &w("convt.weight"), Some(&w("convt.bias")));
            let y: Vec<f64> = u.iter().zip(&x).map(|(u, x)| (u + x).tanh()).collect();
            direct::mse(&y, &widen(&net.target), 1.0).0
        }
        _ => {
            let g = ConvGeom::conv2d(&net.x.0, &[3, 2, 3, 3], None, &Conv2d::new(2, 0)).unwrap();
            let h = direct::leaky_relu(&direct::conv_forward(&g, &x, &w("conv.weight"), None), 0.2);
            let f = direct::linear(&h, &w("fc1.weight"), Some(&w("fc1.bias")), 3, 12, 5);
            let s: Vec<f64> = f.iter().map(|&v| direct::sigmoid(v)).collect();
            let logit = direct::linear(&s, &w("fc2.weight"), Some(&w("fc2.bias")), 3, 5, 1);
            direct::bce_with_logits(&logit, &[1.0; 3], 1.0).0 + 0.5 * f.iter().sum::<f64>() / f.len() as f64
        }
    }
}

/// Central differences of [`loss_f64`] for every parameter and x, h = 1e-4 (f64).
fn fd_grads(net: &Net, which: char) -> Vec<Vec<f64>> {
    let h = 1e-4;
    let mut out = Vec::new();
    for k in 0..=net.params.len() {
        let len = if k < net.params.len() { net.params[k].2.len() } else { net.x.1.len() };
        out.push(
            (0..len)
                .map(|i| {
                    let at = |d: f64| {
                        let mut n = net.clone();
                        let slot = if k < n.params.len() { &mut n.params[k].2[i] } else { &mut n.x.1[i] };
                        // perturb in f64 around the f32 value; the direct loops widen it again
                        let base = *slot as f64;
                        *slot = (base + d) as f32;
                        let real_d = *slot as f64 - base;
                        (loss_f64(&n, which), real_d)
                    };
                    let ((lp, dp), (lm, dm)) = (at(h), at(-h));
                    (lp - lm) / (dp - dm)
                })
                .collect(),
        );
    }
    out
}

fn names(net: &Net) -> Vec<&'static str> {
    net.params.iter().map(|p| p.0).chain(["x"]).collect()
}

#[test]
fn network_gradients_cpu_match_finite_differences() {
    common::poison_pool();
    for (which, net) in [('a', net_a()), ('b', net_b())] {
        let (loss, grads) = tape_grads(&net, which, Backend::Cpu);
        assert!((loss as f64 - loss_f64(&net, which)).abs() < 1e-5, "net {which}: loss {loss} vs f64");
        let fd = fd_grads(&net, which);
        assert_eq!((grads.len(), fd.len()), (names(&net).len(), names(&net).len()), "net {which}: gradients");
        for ((name, g), f) in names(&net).iter().zip(&grads).zip(&fd) {
            let c = compare(&widen(g), f, Tol::new(1e-5, 1e-3));
            assert!(c.pass, "net {which} {name}: tape vs finite differences: {c}");
            assert!(c.max_abs_expected > 1e-4, "net {which} {name}: gradient is trivially small");
        }
    }
}

#[test]
fn network_gradients_gpu_match_cpu() {
    common::poison_pool();
    if !gpu_available() {
        return;
    }
    for (which, net) in [('a', net_a()), ('b', net_b())] {
        let (lc, cpu) = tape_grads(&net, which, Backend::Cpu);
        let (lg, gpu) = tape_grads(&net, which, Backend::Gpu);
        assert!((lc - lg).abs() <= 1e-5 + 1e-4 * lc.abs(), "net {which}: loss gpu {lg} vs cpu {lc}");
        assert_eq!((gpu.len(), cpu.len()), (names(&net).len(), names(&net).len()), "net {which}: gradients");
        for ((name, g), c) in names(&net).iter().zip(&gpu).zip(&cpu) {
            let r = compare(&widen(g), &widen(c), Tol::new(1e-5, 1e-3));
            assert!(r.pass, "net {which} {name}: gpu vs cpu: {r}");
        }
    }
}

#[test]
fn detach_stops_gradients_and_backward_for_filters_parameters() {
    common::poison_pool();
    let backend = Backend::Cpu;
    let a = Param::new("a", Tensor::new(&[3], vec![1.0, 2.0, 3.0], backend).unwrap());
    let b = Param::new("b", Tensor::new(&[3], vec![0.5, -1.0, 2.0], backend).unwrap());
    let mut tape = Tape::new(backend);
    let (va, vb) = (tape.param(&a), tape.param(&b));
    let prod = tape.add(va, vb).unwrap(); // a + b
    let d = tape.detach(prod);
    let both = tape.add(d, va).unwrap(); // (a + b) detached, + a
    let loss = tape.sum(both).unwrap();
    tape.backward(loss).unwrap();
    assert_eq!(a.borrow().grad.as_ref().unwrap().to_vec().unwrap(), vec![1.0; 3]);
    assert!(b.borrow().grad.is_none(), "b is reached only through the detached value");

    a.zero_grad();
    let mut tape = Tape::new(backend);
    let (va, vb) = (tape.param(&a), tape.param(&b));
    let s = tape.add(va, vb).unwrap();
    let s = tape.add(s, vb).unwrap(); // a + 2b: b used twice
    let loss = tape.sum(s).unwrap();
    tape.backward_for(loss, |p| p.same(&b)).unwrap();
    assert!(a.borrow().grad.is_none(), "a was not asked for");
    assert_eq!(b.borrow().grad.as_ref().unwrap().to_vec().unwrap(), vec![2.0; 3]);
    // a second backward pass adds into the gradient
    tape.backward_for(loss, |p| p.same(&b)).unwrap();
    assert_eq!(b.borrow().grad.as_ref().unwrap().to_vec().unwrap(), vec![4.0; 3]);
}

#[test]
fn backward_needs_a_scalar_loss() {
    common::poison_pool();
    let mut tape = Tape::new(Backend::Cpu);
    let x = tape.input(Tensor::from_vec(&[2], vec![1.0, 2.0]).unwrap());
    let e = tape.backward(x).unwrap_err();
    assert!(e.to_string().contains("scalar") && e.to_string().contains("[2]"), "{e}");
}

/// Two Adam steps (β 0.9/0.999, lr 0.1) computed by hand: step 1 moves every weight with a
/// non-zero gradient by lr·sign(g); step 2 follows m̂ = m/(1 − 0.81), v̂ = v/(1 − 0.998001).
fn adam_by_hand(backend: Backend) {
    let p = Param::new("w", Tensor::new(&[3], vec![1.0, -2.0, 0.5], backend).unwrap());
    let kind = OptimizerKind::Adam { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 };
    let mut opt = Optimizer::new(kind, vec![p.clone()]);
    for (g, want) in [([0.1f32, -0.2, 0.0], [0.9f32, -1.9, 0.5]), ([0.2, 0.2, 0.1], [0.8034818, -1.9052632, 0.4255863])]
    {
        p.borrow_mut().grad = Some(Tensor::new(&[3], g.to_vec(), backend).unwrap());
        opt.step().unwrap();
        let got = p.borrow().value.to_vec().unwrap();
        assert_eq!(got.len(), want.len());
        for (i, (a, b)) in got.iter().zip(want).enumerate() {
            assert!((a - b).abs() < 2e-6, "{backend} step {} w[{i}] = {a}, by hand {b}", opt.steps);
        }
    }
    let d = p.borrow();
    let m = d.state.iter().find(|s| s.0 == "m").unwrap().1.to_vec().unwrap();
    let v = d.state.iter().find(|s| s.0 == "v").unwrap().1.to_vec().unwrap();
    assert_eq!((m.len(), v.len()), (3, 3));
    for (a, b) in m.iter().zip([0.029f32, 0.002, 0.01]) {
        assert!((a - b).abs() < 1e-7, "{backend} m {a} vs {b}");
    }
    for (a, b) in v.iter().zip([4.999e-5f32, 7.996e-5, 1e-5]) {
        assert!((a - b).abs() < 1e-4 * b, "{backend} v {a} vs {b}");
    }
}

#[test]
fn adam_matches_hand_computation() {
    common::poison_pool();
    adam_by_hand(Backend::Cpu);
    if gpu_available() {
        adam_by_hand(Backend::Gpu);
    }
}

#[test]
fn sgd_steps_by_the_gradient() {
    common::poison_pool();
    let p = Param::new("w", Tensor::from_vec(&[2], vec![1.0, 2.0]).unwrap());
    let mut opt = Optimizer::new(OptimizerKind::sgd(0.5), vec![p.clone()]);
    p.borrow_mut().grad = Some(Tensor::from_vec(&[2], vec![0.25, -1.0]).unwrap());
    opt.step().unwrap();
    assert_eq!(p.borrow().value.to_vec().unwrap(), vec![0.875, 2.5]);
}

/// What one run of [`forked_net`] produced: the loss, every parameter's and kept leaf's
/// gradient, the running statistics, and the forks that ran at once.
#[derive(Debug, PartialEq)]
struct ForkRun {
    loss: Vec<f32>,
    outputs: Vec<Vec<f32>>,
    grads: Vec<Vec<f32>>,
    running: Vec<Vec<f32>>,
    forks: usize,
}

/// Two branches that share the input `x` and the parameter `ws` (each reads both, so
/// their gradients are sums across the branches), the left one with batch norm in
/// training mode, a kept leaf and a fork of its own; then a loss that reads `x` again.
/// `fork` records the branches with [`Tape::fork`], else one after the other; `back`, if
/// given, is the pool the backward pass runs in.
fn forked_net(fork: bool, back: Option<&rayon::ThreadPool>) -> ForkRun {
    let cpu = Backend::Cpu;
    let t = |shape: &[usize], seed: u64, scale: f32| {
        Tensor::new(shape, rand_vec(seed, shape.iter().product(), scale), cpu).unwrap()
    };
    let (wl, wr, ws) = (
        Param::new("wl", t(&[4, 3, 4, 4], 1, 0.3)),
        Param::new("wr", t(&[4, 3, 4, 4], 2, 0.3)),
        Param::new("ws", t(&[4, 3, 4, 4], 3, 0.3)),
    );
    let gamma = Param::new("gamma", Tensor::new(&[4], vec![1.1, 0.9, 1.2, 0.8], cpu).unwrap());
    let beta = Param::new("beta", t(&[4], 4, 0.2));
    let (mut rm, mut rv) = (Tensor::zeros(&[4], cpu).unwrap(), Tensor::new(&[4], vec![1.0; 4], cpu).unwrap());
    let mut tape = Tape::new(cpu);
    let x = tape.input_with_grad(t(&[3, 3, 10, 10], 5, 1.0));
    let mut kept = None;
    let mut left = |tp: &mut Tape| {
        let (w, s, g, b) = (tp.param(&wl), tp.param(&ws), tp.param(&gamma), tp.param(&beta));
        let h = tp.conv2d(x, w, None, Conv2d::new(2, 1))?;
        let h = tp.batch_norm2d_act(h, g, b, &mut rm, &mut rv, BN, Mode::Train, 0.2)?;
        let (u, v) = tp.fork(|tp| tp.tanh(h), |tp| tp.sigmoid(h))?;
        let h = tp.add(u, v)?;
        let y = tp.conv_transpose2d(h, s, None, ConvTranspose2d::new(2, 1, 0))?;
        let c = tp.input_with_grad(t(&[3, 3, 10, 10], 6, 0.5));
        kept = Some(c);
        tp.mse(y, c)
    };
    let right = |tp: &mut Tape| {
        let (w, s) = (tp.param(&wr), tp.param(&ws));
        let h = tp.conv2d(x, w, None, Conv2d::new(2, 1))?;
        let h = tp.leaky_relu(h, 0.2)?;
        let y = tp.conv_transpose2d(h, s, None, ConvTranspose2d::new(2, 1, 0))?;
        let y = tp.add(y, x)?;
        tp.mean(y)
    };
    let (l, r) = if fork {
        tape.fork(left, right).unwrap()
    } else {
        let l = left(&mut tape).unwrap();
        (l, right(&mut tape).unwrap())
    };
    let s = tape.add(l, r).unwrap();
    let m = tape.mean(x).unwrap();
    let loss = tape.add(s, m).unwrap();
    match back {
        Some(pool) => pool.install(|| tape.backward(loss)).unwrap(),
        None => tape.backward(loss).unwrap(),
    }
    let v = |t: &Tensor| t.to_vec().unwrap();
    let mut grads: Vec<Vec<f32>> =
        [&wl, &wr, &ws, &gamma, &beta].iter().map(|p| v(p.borrow().grad.as_ref().unwrap())).collect();
    grads.push(v(tape.grad(x).unwrap()));
    grads.push(v(tape.grad(kept.unwrap()).unwrap()));
    let run = ForkRun {
        loss: v(&tape.value(loss)),
        outputs: vec![v(&tape.value(l)), v(&tape.value(r))],
        grads,
        running: vec![v(&rm), v(&rv)],
        forks: tape.forks(),
    };
    run
}

#[test]
fn a_fork_records_and_differentiates_as_one_branch_after_the_other() {
    common::poison_pool();
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    // the reference: one thread, every fork one branch after the other
    let plain = one.install(|| forked_net(false, None));
    assert_eq!(plain.forks, 0);
    // on two threads the outer fork runs at once, the one inside its branch in order
    let forked = two.install(|| forked_net(true, None));
    assert_eq!(forked.forks, 1);
    // the same bits: every op's result is independent of its threads, the sums keep their order
    assert_eq!(ForkRun { forks: 0, ..forked }, plain);
    // unforked on two threads, the inner fork runs at once instead
    let inner = two.install(|| forked_net(false, None));
    assert_eq!(inner.forks, 1);
    assert_eq!(ForkRun { forks: 0, ..inner }, plain);
    // on one thread a fork runs its branches in order
    assert_eq!(one.install(|| forked_net(true, None)), plain);
    // recorded at once, differentiated on one thread (the branches one after the other)
    assert_eq!(ForkRun { forks: 0, ..two.install(|| forked_net(true, Some(&one))) }, plain);
}

#[test]
fn backward_inside_a_fork_branch_is_refused() {
    common::poison_pool();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    pool.install(|| {
        let mut tape = Tape::new(Backend::Cpu);
        let x = tape.input(Tensor::from_vec(&[2], vec![1.0, 2.0]).unwrap());
        let err = tape
            .fork(
                |t| {
                    let s = t.sum(x)?;
                    t.backward(s).map(|_| s)
                },
                |t| t.sum(x),
            )
            .unwrap_err();
        assert!(err.to_string().contains("inside a fork's branch"), "{err}");
        assert_eq!(tape.len(), 1, "a failed fork records nothing");
    });
}
