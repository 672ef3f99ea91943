//! The contrastive-descriptor ops: row-wise L2 normalisation, the similarity matrix
//! (`linear` with b as the weight) and the row-wise softmax cross-entropy with index and
//! multi-positive targets and self-pairs excluded, on both backends, through the tape
//! (InfoNCE, NT-Xent), and their refusals.
//!
//! Tolerances, `max|err| ≤ atol + rtol·max|ref|` with the worst element reported:
//! GPU vs CPU atol 1e-5, rtol 1e-4 (the audit's), shapes compared too; CPU f32 gradients
//! vs f64 central finite differences atol 1e-5, rtol 1e-4, the direct f64 gradients vs the
//! same differences 1e-9 + 1e-7·max; the tape through whole losses atol 1e-5, rtol 1e-3
//! (CPU vs differences and GPU vs CPU). The CPU against the direct loops at every audited
//! case runs in cpu_reference.rs.

mod common;

use common::{assert_rows, cases_of, central_differences, check_cases, check_contrastive_gradients, gpu_available};
use loopgan::audit::cases::ContrastiveCase;
use loopgan::audit::compare::{compare_tensors, widen};
use loopgan::audit::{compare, contrastive, Tol};
use loopgan::cpu::direct;
use loopgan::cpu::direct_contrastive as dc;
use loopgan::ops::SoftmaxCrossEntropy;
use loopgan::shape::L2_NORMALIZE_EPS;
use loopgan::tape::{Param, Tape};
use loopgan::{ops, Backend, Error, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const AUDIT: Tol = Tol::new(1e-5, 1e-4);

fn backends() -> Vec<Backend> {
    [Backend::Cpu].into_iter().chain(gpu_available().then_some(Backend::Gpu)).collect()
}

fn rand_vec(seed: u64, n: usize, scale: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0) * scale).collect()
}

fn gpu_matches_cpu(op: &str, at_least: usize) {
    common::poison_pool();
    if gpu_available() {
        let cases = cases_of(op, 2);
        assert!(cases.len() >= at_least, "descriptor-head and awkward {op} cases, got {}", cases.len());
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

#[test]
fn l2_normalize_matches_cpu() {
    gpu_matches_cpu("l2_normalize", 8);
}

#[test]
fn softmax_cross_entropy_matches_cpu() {
    gpu_matches_cpu("softmax_cross_entropy", 9);
}

#[test]
fn similarity_cases_are_audited_as_linear() {
    let sim: Vec<_> = cases_of("linear", 2).into_iter().filter(|(n, _)| n.starts_with("similarity")).collect();
    assert_eq!(sim.len(), 3);
    if gpu_available() {
        assert_rows(&check_cases(&sim, Backend::Gpu));
    }
}

/// One op's outputs on `backend` with their shapes: (name, shape, values).
type Shaped = Vec<(&'static str, Vec<usize>, Vec<f32>)>;

fn run_ops(backend: Backend, x: &[f32], shape: &[usize], g: &[f32], p: Option<&SoftmaxCrossEntropy>) -> Shaped {
    let xt = Tensor::new(shape, x.to_vec(), backend).unwrap();
    let (y, dx) = match p {
        None => {
            let gt = Tensor::new(shape, g.to_vec(), backend).unwrap();
            let eps = L2_NORMALIZE_EPS;
            (ops::l2_normalize(&xt, eps).unwrap(), ops::l2_normalize_backward(&xt, &gt, eps).unwrap())
        }
        Some(p) => {
            let gt = Tensor::new(&[], g.to_vec(), backend).unwrap();
            (ops::softmax_cross_entropy(&xt, p).unwrap(), ops::softmax_cross_entropy_backward(&xt, p, &gt).unwrap())
        }
    };
    vec![("y", y.shape().to_vec(), y.to_vec().unwrap()), ("grad_x", dx.shape().to_vec(), dx.to_vec().unwrap())]
}

fn assert_same(what: &str, got: &Shaped, want: &Shaped) {
    let names = |s: &Shaped| s.iter().map(|t| t.0).collect::<Vec<_>>();
    assert_eq!(names(got), names(want), "{what}: other tensors");
    for ((name, gs, gv), (_, ws, wv)) in got.iter().zip(want) {
        let c = compare_tensors(name, gs, &widen(gv), ws, &widen(wv), AUDIT);
        assert!(c.pass, "{what}: {c}");
    }
}

/// GPU against CPU outside the audit, shapes included: a zero row, a row below eps, large
/// logits, self-pairs excluded with several positives. And the same comparison fails once
/// one GPU value is off, so a differing GPU result cannot pass.
#[test]
fn gpu_results_have_the_cpu_shapes_and_values_and_a_difference_fails() {
    common::poison_pool();
    if !gpu_available() {
        return;
    }
    let (n, d) = (6, 37);
    let mut x = rand_vec(1, n * d, 1.0);
    x[2 * d..3 * d].fill(0.0);
    x[4 * d..5 * d].iter_mut().for_each(|v| *v *= 1e-14);
    // the gradient of a row below eps is g/eps: scaled down so that it stays of order one
    // like the others, and every row counts in the bound
    let mut g = rand_vec(2, n * d, 1.0);
    for r in [2, 4] {
        g[r * d..(r + 1) * d].iter_mut().for_each(|v| *v *= 1e-12);
    }
    let l2 = [Backend::Gpu, Backend::Cpu].map(|b| run_ops(b, &x, &[n, d], &g, None));
    assert_same("l2_normalize with a zero row", &l2[0], &l2[1]);

    let (n, m) = (7, 9);
    let logits: Vec<f32> = rand_vec(3, n * m, 30.0).iter().map(|v| v + 5e3).collect();
    let sets = vec![vec![1, 8], vec![0], vec![], vec![4, 5, 6, 0], vec![3], vec![8], vec![0, 1, 2, 3, 4, 5, 8]];
    let p = SoftmaxCrossEntropy::sets(sets).excluding_self();
    let ce = [Backend::Gpu, Backend::Cpu].map(|b| run_ops(b, &logits, &[n, m], &[1.5], Some(&p)));
    assert_same("softmax_cross_entropy sets", &ce[0], &ce[1]);
    let pi = SoftmaxCrossEntropy::index(vec![8, 0, 4, 2, 6, 6, 1]);
    let ci = [Backend::Gpu, Backend::Cpu].map(|b| run_ops(b, &logits, &[n, m], &[0.7], Some(&pi)));
    assert_same("softmax_cross_entropy index", &ci[0], &ci[1]);

    let mut off = ci[0].clone();
    off[1].2[10] += 1e-3;
    let c = compare_tensors("grad_x", &off[1].1, &widen(&off[1].2), &ci[1][1].1, &widen(&ci[1][1].2), AUDIT);
    assert!(!c.pass && c.worst_index == 10, "an altered GPU value passed: {c}");
    let c = compare_tensors("grad_x", &[n * m], &widen(&ci[0][1].2), &ci[1][1].1, &widen(&ci[1][1].2), AUDIT);
    assert!(!c.pass, "a GPU result of another shape passed: {c}");
}

/// A zero row stays 0 with gradient g/eps, a row below eps is x/eps, and neither disturbs
/// the others, on each backend.
#[test]
fn zero_rows_stay_finite() {
    common::poison_pool();
    let (n, d) = (3, 5);
    let mut x = rand_vec(4, n * d, 1.0);
    x[d..2 * d].fill(0.0);
    x[2 * d..].iter_mut().for_each(|v| *v *= 1e-13);
    let g = rand_vec(5, n * d, 1.0);
    for backend in backends() {
        let out = run_ops(backend, &x, &[n, d], &g, None);
        let (y, dx) = (&out[0].2, &out[1].2);
        assert!(y.iter().chain(dx).all(|v| v.is_finite()), "{backend}: not finite");
        assert!(y[d..2 * d].iter().all(|&v| v == 0.0), "{backend}: a zero row must stay 0");
        for j in d..2 * d {
            assert!((dx[j] - g[j] * 1e12).abs() <= 1e-5 * (g[j] * 1e12).abs(), "{backend}: zero row's gradient");
        }
        for j in 2 * d..3 * d {
            assert!((y[j] - x[j] * 1e12).abs() <= 1e-5 * (x[j] * 1e12).abs() + 1e-12, "{backend}: x/eps below eps");
        }
        let alone = run_ops(backend, &x[..d], &[1, d], &g[..d], None);
        assert_eq!(&y[..d], &alone[0].2[..], "{backend}: rows are independent");
    }
}

/// Adding a constant to every logit changes neither the loss nor its gradient (the max is
/// subtracted), and logits of ±1e30 stay finite, on each backend.
#[test]
fn large_logits_do_not_overflow() {
    common::poison_pool();
    let (n, m) = (4, 9);
    // multiples of 1/128, so that adding 1e4 is exact in f32 (its ulp there is 1/1024)
    let base: Vec<f32> = rand_vec(6, n * m, 8.0).iter().map(|v| (v * 128.0).round() / 128.0).collect();
    let p = SoftmaxCrossEntropy::index(vec![8, 0, 4, 2]);
    for backend in backends() {
        let plain = run_ops(backend, &base, &[n, m], &[1.0], Some(&p));
        let shifted: Vec<f32> = base.iter().map(|v| v + 1e4).collect();
        let big = run_ops(backend, &shifted, &[n, m], &[1.0], Some(&p));
        for k in 0..2 {
            let c = compare(&widen(&big[k].2), &widen(&plain[k].2), AUDIT);
            assert!(c.pass, "{backend}: {} moved under a shift of 1e4: {c}", big[k].0);
        }
        let huge: Vec<f32> = base.iter().map(|v| v * 1e29).collect();
        let h = run_ops(backend, &huge, &[n, m], &[1.0], Some(&p));
        assert!(h[0].2[0].is_finite() && h[1].2.iter().all(|v| v.is_finite()), "{backend}: ±1e30 logits: {h:?}");
        let (exact, _) = dc::softmax_cross_entropy(&widen(&huge), &p.geom("t", &[n, m]).unwrap(), 1.0);
        assert!((h[0].2[0] as f64 - exact).abs() <= 1e-5 * exact.abs(), "{backend}: {} vs {exact}", h[0].2[0]);
    }
}

#[test]
fn l2_normalize_gradient_matches_finite_differences() {
    common::poison_pool();
    // (a row of one value has gradient 0: y = sign(x))
    for x in [vec![5, 37], vec![3, 65], vec![70, 3], vec![1, 2]] {
        check_contrastive_gradients(ContrastiveCase::L2Normalize { x, eps: 1e-12 }, 1e-6);
    }
}

#[test]
fn softmax_cross_entropy_gradient_matches_finite_differences() {
    common::poison_pool();
    let ce = |n, m, p, amp, offset| ContrastiveCase::SoftmaxCrossEntropy { logits: vec![n, m], p, amp, offset };
    check_contrastive_gradients(ce(5, 7, SoftmaxCrossEntropy::index(vec![3, 0, 6, 6, 1]), 3.0, 0.0), 1e-5);
    check_contrastive_gradients(
        ce(6, 6, SoftmaxCrossEntropy::index(contrastive::two_view_targets(3)).excluding_self(), 4.0, 0.0),
        1e-5,
    );
    let labels = [0, 1, 0, 2, 1, 0, 3];
    let p = SoftmaxCrossEntropy::sets(contrastive::same_label_sets(&labels)).excluding_self();
    check_contrastive_gradients(ce(7, 7, p, 3.0, 1.0), 1e-5);
    check_contrastive_gradients(ce(3, 130, SoftmaxCrossEntropy::index(vec![129, 64, 0]), 2.0, 0.0), 1e-5);
    let (pos, ex) = contrastive::window_sets(9, 11, 1, 4);
    check_contrastive_gradients(ce(9, 11, SoftmaxCrossEntropy::sets(pos).excluding(ex), 3.0, 0.0), 1e-5);
}

/// The rows' losses are independent and the mean counts only rows with positives: the
/// multi-positive loss with one positive per row is the index loss, and a row without
/// positives changes nothing but the count.
#[test]
fn one_positive_sets_are_the_index_form_and_empty_rows_are_left_out() {
    common::poison_pool();
    let (n, m) = (5, 7);
    let x = rand_vec(7, n * m, 4.0);
    let t = vec![3, 0, 6, 6, 1];
    for backend in backends() {
        let index = run_ops(backend, &x, &[n, m], &[1.0], Some(&SoftmaxCrossEntropy::index(t.clone())));
        let sets = SoftmaxCrossEntropy::sets(t.iter().map(|&c| vec![c]).collect());
        let one = run_ops(backend, &x, &[n, m], &[1.0], Some(&sets));
        assert_same(&format!("{backend}: sets of one vs index"), &one, &index);
        let mut s: Vec<Vec<usize>> = t.iter().map(|&c| vec![c]).collect();
        s[2].clear();
        let four = run_ops(backend, &x, &[n, m], &[1.0], Some(&SoftmaxCrossEntropy::sets(s)));
        let rows: Vec<usize> = vec![0, 1, 3, 4];
        let xs: Vec<f32> = rows.iter().flat_map(|&r| x[r * m..(r + 1) * m].to_vec()).collect();
        let ts: Vec<usize> = rows.iter().map(|&r| t[r]).collect();
        let kept = run_ops(backend, &xs, &[4, m], &[1.0], Some(&SoftmaxCrossEntropy::index(ts)));
        assert!((four[0].2[0] - kept[0].2[0]).abs() <= 1e-6 * kept[0].2[0].abs(), "{backend}: empty row counted");
        assert!(four[1].2[2 * m..3 * m].iter().all(|&v| v == 0.0), "{backend}: an empty row has gradient 0");
    }
}

/// The self-pair of each row gets gradient exactly 0 and takes no part in the softmax.
#[test]
fn excluded_self_pairs_get_no_gradient() {
    common::poison_pool();
    let n = 6;
    let x = rand_vec(8, n * n, 5.0);
    let p = SoftmaxCrossEntropy::index(contrastive::two_view_targets(3)).excluding_self();
    for backend in backends() {
        let out = run_ops(backend, &x, &[n, n], &[1.0], Some(&p));
        for i in 0..n {
            assert_eq!(out[1].2[i * n + i], 0.0, "{backend}: row {i}'s self-pair");
            // each row's gradient sums to 0: softmax sums to 1 over the included columns
            let s: f32 = out[1].2[i * n..(i + 1) * n].iter().sum();
            assert!(s.abs() < 1e-6, "{backend}: row {i} sums to {s}");
        }
        // changing the excluded entries changes nothing
        let mut y = x.clone();
        (0..n).for_each(|i| y[i * n + i] = 1e3);
        let moved = run_ops(backend, &y, &[n, n], &[1.0], Some(&p));
        assert_eq!(moved[0].2, out[0].2, "{backend}: the diagonal reached the loss");
    }
}

/// Entries an excluded set leaves out get gradient exactly 0 and take no part in the loss,
/// on columns past the 64-thread workgroup too: the loss equals the one over only the
/// included columns, gathered into a narrower row.
#[test]
fn excluded_sets_get_no_gradient_and_are_as_if_absent() {
    common::poison_pool();
    let (n, m) = (3, 70);
    let x = rand_vec(9, n * m, 4.0);
    let ex: Vec<Vec<usize>> = vec![vec![66, 1, 30], (0..m).filter(|&j| j % 3 == 0 && j != 9).collect(), vec![]];
    let pos = vec![vec![65], vec![9, 67], vec![0, 69]];
    let p = SoftmaxCrossEntropy::sets(pos.clone()).excluding(ex.clone());
    for backend in backends() {
        let out = run_ops(backend, &x, &[n, m], &[1.0], Some(&p));
        for (i, set) in ex.iter().enumerate() {
            for &c in set {
                assert_eq!(out[1].2[i * m + c], 0.0, "{backend}: excluded ({i}, {c})");
            }
        }
        // each row's loss as a row of the included columns alone, positives renumbered
        for i in 0..n {
            let keep: Vec<usize> = (0..m).filter(|j| !ex[i].contains(j)).collect();
            let row: Vec<f32> = keep.iter().map(|&j| x[i * m + j]).collect();
            let renum = vec![pos[i].iter().map(|c| keep.iter().position(|k| k == c).unwrap()).collect()];
            let alone = run_ops(backend, &row, &[1, keep.len()], &[1.0], Some(&SoftmaxCrossEntropy::sets(renum)));
            let one = SoftmaxCrossEntropy::sets((0..n).map(|r| if r == i { pos[i].clone() } else { vec![] }).collect())
                .excluding(ex.clone());
            let got = run_ops(backend, &x, &[n, m], &[1.0], Some(&one));
            let (g, w) = (got[0].2[0], alone[0].2[0]);
            assert!(
                (g - w).abs() <= 1e-6 + 1e-5 * w.abs(),
                "{backend}: row {i} {g} vs {w} without the excluded columns"
            );
        }
        // moving excluded entries changes nothing
        let mut y = x.clone();
        ex.iter().enumerate().for_each(|(i, set)| set.iter().for_each(|&c| y[i * m + c] = 1e3));
        let moved = run_ops(backend, &y, &[n, m], &[1.0], Some(&p));
        assert_eq!(moved[0].2, out[0].2, "{backend}: an excluded entry reached the loss");
    }
}

#[test]
fn results_are_deterministic_and_independent_of_the_thread_count() {
    common::poison_pool();
    let (n, d) = (33, 130);
    let x = rand_vec(9, n * d, 1.0);
    let g = rand_vec(10, n * d, 1.0);
    let logits = rand_vec(11, n * n, 10.0);
    let p = SoftmaxCrossEntropy::index((0..n).map(|i| (i + 1) % n).collect()).excluding_self();
    let bits = |b: Backend| {
        let mut v = run_ops(b, &x, &[n, d], &g, None);
        v.extend(run_ops(b, &logits, &[n, n], &[1.0], Some(&p)));
        v.into_iter().map(|(_, _, v)| v.iter().map(|f| f.to_bits()).collect::<Vec<u32>>()).collect::<Vec<_>>()
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| bits(Backend::Cpu));
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| bits(Backend::Cpu));
    assert!(one == three, "the CPU results depend on the thread count");
    if gpu_available() {
        assert!(bits(Backend::Gpu) == bits(Backend::Gpu), "the GPU results differ between runs");
    }
}

/// The losses on the tape: a projection W `[8, 37]` shared by two inputs, xa `[5, 37]` and
/// xb `[7, 37]`; za, zb their L2-normalised projections; InfoNCE of `za·zbᵀ/0.1` with index
/// targets, plus an NT-Xent-like loss of za against itself, `similarity(za, za, 0.5)` (one
/// var as both sides: its gradient is the sum) with self-pairs excluded, plus half a
/// supervised contrastive loss of `za·zbᵀ/0.1` with positive sets (one row without any).
struct Losses {
    w: Vec<f32>,
    xa: Vec<f32>,
    xb: Vec<f32>,
}

const W: [usize; 2] = [8, 37];
const XA: [usize; 2] = [5, 37];
const XB: [usize; 2] = [7, 37];

fn infonce() -> SoftmaxCrossEntropy {
    SoftmaxCrossEntropy::index(vec![3, 0, 6, 6, 1])
}

fn ntxent() -> SoftmaxCrossEntropy {
    SoftmaxCrossEntropy::index(vec![4, 3, 1, 1, 0]).excluding_self()
}

fn supcon() -> SoftmaxCrossEntropy {
    SoftmaxCrossEntropy::sets(vec![vec![0, 5], vec![1], vec![], vec![2, 3, 4], vec![6]])
}

/// The loss and the gradients of w, xa, xb on `backend`.
fn tape_losses(l: &Losses, backend: Backend) -> (f32, Vec<Vec<f32>>) {
    let w = Param::new("proj.weight", Tensor::new(&W, l.w.clone(), backend).unwrap());
    let mut tape = Tape::new(backend);
    let vw = tape.param(&w);
    let xa = tape.input_with_grad(Tensor::new(&XA, l.xa.clone(), backend).unwrap());
    let xb = tape.input_with_grad(Tensor::new(&XB, l.xb.clone(), backend).unwrap());
    let ha = tape.linear(xa, vw, None).unwrap();
    let hb = tape.linear(xb, vw, None).unwrap();
    let za = tape.l2_normalize(ha, L2_NORMALIZE_EPS).unwrap();
    let zb = tape.l2_normalize(hb, L2_NORMALIZE_EPS).unwrap();
    let s = tape.similarity(za, zb, 0.1).unwrap();
    let l1 = tape.softmax_cross_entropy(s, &infonce()).unwrap();
    let ss = tape.similarity(za, za, 0.5).unwrap();
    let l2 = tape.softmax_cross_entropy(ss, &ntxent()).unwrap();
    let l3 = tape.softmax_cross_entropy(s, &supcon()).unwrap();
    let l3 = tape.scale(l3, 0.5).unwrap();
    let loss = tape.add(l1, l2).unwrap();
    let loss = tape.add(loss, l3).unwrap();
    let value = tape.item(loss).unwrap();
    tape.backward(loss).unwrap();
    let gw = w.borrow().grad.as_ref().unwrap().to_vec().unwrap();
    (value, vec![gw, tape.grad(xa).unwrap().to_vec().unwrap(), tape.grad(xb).unwrap().to_vec().unwrap()])
}

/// The same loss in f64 through the direct loops.
fn loss_f64(w: &[f64], xa: &[f64], xb: &[f64]) -> f64 {
    let (o, i) = (W[0], W[1]);
    let za = dc::l2_normalize(&direct::linear(xa, w, None, XA[0], i, o), o, 1e-12);
    let zb = dc::l2_normalize(&direct::linear(xb, w, None, XB[0], i, o), o, 1e-12);
    let s: Vec<f64> = direct::linear(&za, &zb, None, XA[0], o, XB[0]).iter().map(|v| v / 0.1).collect();
    let ss: Vec<f64> = direct::linear(&za, &za, None, XA[0], o, XA[0]).iter().map(|v| v / 0.5).collect();
    let ce = |x: &[f64], p: SoftmaxCrossEntropy, shape: [usize; 2]| {
        dc::softmax_cross_entropy(x, &p.geom("t", &shape).unwrap(), 1.0).0
    };
    ce(&s, infonce(), [5, 7]) + ce(&ss, ntxent(), [5, 5]) + 0.5 * ce(&s, supcon(), [5, 7])
}

fn losses() -> Losses {
    Losses { w: rand_vec(21, 8 * 37, 0.3), xa: rand_vec(22, 5 * 37, 1.0), xb: rand_vec(23, 7 * 37, 1.0) }
}

#[test]
fn contrastive_losses_on_the_tape_match_finite_differences() {
    common::poison_pool();
    let l = losses();
    let (value, grads) = tape_losses(&l, Backend::Cpu);
    let (w, xa, xb) = (widen(&l.w), widen(&l.xa), widen(&l.xb));
    let exact = loss_f64(&w, &xa, &xb);
    assert!((value as f64 - exact).abs() <= 1e-5 + 1e-5 * exact.abs(), "loss {value} vs f64 {exact}");
    let h = 1e-5;
    for (k, name) in ["proj.weight", "xa", "xb"].iter().enumerate() {
        let fd = central_differences([&w, &xa, &xb][k], h, |v| {
            let mut all = [&w[..], &xa[..], &xb[..]];
            all[k] = v;
            loss_f64(all[0], all[1], all[2])
        });
        let c = compare(&widen(&grads[k]), &fd, Tol::new(1e-5, 1e-3));
        assert!(c.pass, "{name}: tape vs finite differences: {c}");
        assert!(c.max_abs_expected > 1e-3, "{name}: gradient is trivially small");
    }
}

#[test]
fn contrastive_losses_on_the_tape_gpu_match_cpu() {
    common::poison_pool();
    if !gpu_available() {
        return;
    }
    let l = losses();
    let (lc, cpu) = tape_losses(&l, Backend::Cpu);
    let (lg, gpu) = tape_losses(&l, Backend::Gpu);
    assert!((lc - lg).abs() <= 1e-5 + 1e-4 * lc.abs(), "loss gpu {lg} vs cpu {lc}");
    assert_eq!((gpu.len(), cpu.len()), (3, 3), "one gradient per input");
    for ((name, g), c) in ["proj.weight", "xa", "xb"].iter().zip(&gpu).zip(&cpu) {
        let r = compare(&widen(g), &widen(c), Tol::new(1e-5, 1e-3));
        assert!(r.pass, "{name}: gpu vs cpu: {r}");
    }
}

fn shape_error(e: Error, op: &str, words: &[&str]) {
    let msg = e.to_string();
    assert!(matches!(&e, Error::Shape { op: o, .. } if *o == op), "{op}: {msg}");
    for w in words {
        assert!(msg.contains(w), "{op}: `{w}` missing from: {msg}");
    }
}

/// Wrong-shaped or out-of-range targets, and inputs that do not fit, are shape errors found
/// before any kernel runs (an out-of-range index is never read), on each backend.
#[test]
fn bad_targets_and_shapes_are_refused() {
    common::poison_pool();
    for backend in backends() {
        let t = |shape: &[usize]| Tensor::new(shape, vec![0.5; shape.iter().product()], backend).unwrap();
        let logits = t(&[3, 4]);
        let ce = |p: SoftmaxCrossEntropy| ops::softmax_cross_entropy(&logits, &p).unwrap_err();
        const OP: &str = "softmax_cross_entropy";
        shape_error(ce(SoftmaxCrossEntropy::index(vec![0, 1])), OP, &["[3]", "2 indices", "[3, 4]"]);
        shape_error(ce(SoftmaxCrossEntropy::index(vec![0, 1, 4])), OP, &["target 4 of row 2", "out of range", "0..4"]);
        shape_error(ce(SoftmaxCrossEntropy::index(vec![0, usize::MAX, 1])), OP, &["out of range"]);
        shape_error(ce(SoftmaxCrossEntropy::sets(vec![vec![1], vec![]])), OP, &["2 positive sets"]);
        shape_error(ce(SoftmaxCrossEntropy::sets(vec![vec![1], vec![2, 0, 2], vec![]])), OP, &["appears twice"]);
        shape_error(ce(SoftmaxCrossEntropy::sets(vec![vec![], vec![], vec![]])), OP, &["no row has a positive"]);
        shape_error(ce(SoftmaxCrossEntropy::index(vec![1, 1, 0]).excluding_self()), OP, &["row 1", "self-pair"]);
        let ex = |sets: Vec<Vec<usize>>| ce(SoftmaxCrossEntropy::index(vec![0, 1, 2]).excluding(sets));
        shape_error(ex(vec![vec![1], vec![]]), OP, &["excluded must be [3]", "got 2"]);
        shape_error(ex(vec![vec![1], vec![], vec![4]]), OP, &["excluded column 4 of row 2", "0..4"]);
        shape_error(ex(vec![vec![1], vec![3, 0, 3], vec![]]), OP, &["column 3 appears twice", "row 1"]);
        shape_error(ex(vec![vec![1], vec![0, 1], vec![]]), OP, &["target 1 of row 1", "excluded set"]);
        let e = ops::softmax_cross_entropy(&t(&[12]), &SoftmaxCrossEntropy::index(vec![0])).unwrap_err();
        shape_error(e, OP, &["2-D", "[12]"]);
        let e = ops::softmax_cross_entropy(&t(&[0, 4]), &SoftmaxCrossEntropy::index(vec![])).unwrap_err();
        shape_error(e, OP, &["empty"]);
        let p = SoftmaxCrossEntropy::index(vec![0, 1, 2]);
        let e = ops::softmax_cross_entropy_backward(&logits, &p, &t(&[1])).unwrap_err();
        shape_error(e, "softmax_cross_entropy backward", &["upstream gradient", "[]"]);
        let e = ops::softmax_cross_entropy_backward(&logits, &SoftmaxCrossEntropy::index(vec![9, 0, 0]), &t(&[]))
            .unwrap_err();
        shape_error(e, "softmax_cross_entropy backward", &["out of range"]);

        let x = t(&[3, 5]);
        for eps in [0.0, -1e-12, f32::NAN, f32::INFINITY] {
            shape_error(ops::l2_normalize(&x, eps).unwrap_err(), "l2_normalize", &["eps must be finite and > 0"]);
        }
        shape_error(ops::l2_normalize(&t(&[2, 3, 4]), 1e-12).unwrap_err(), "l2_normalize", &["2-D", "[2, 3, 4]"]);
        let e = ops::l2_normalize_backward(&x, &t(&[3, 4]), 1e-12).unwrap_err();
        shape_error(e, "l2_normalize backward", &["grad_y", "[3, 5]", "[3, 4]"]);

        let mut tape = Tape::new(backend);
        let (a, b) = (tape.input(t(&[3, 5])), tape.input(t(&[4, 6])));
        shape_error(tape.similarity(a, b, 0.1).unwrap_err(), "similarity", &["[3, 5]", "[4, 6]", "same row length"]);
        for temp in [0.0, -0.1, f32::NAN] {
            shape_error(tape.similarity(a, a, temp).unwrap_err(), "similarity", &["temperature"]);
        }
        let c = tape.input(t(&[3, 4]));
        let e = tape.softmax_cross_entropy(c, &SoftmaxCrossEntropy::index(vec![0, 3, 7])).unwrap_err();
        shape_error(e, OP, &["target 7"]);
    }
    if gpu_available() {
        let on = |b| Tensor::new(&[2, 3], vec![0.5; 6], b).unwrap();
        let e = ops::l2_normalize_backward(&on(Backend::Cpu), &on(Backend::Gpu), 1e-12).unwrap_err();
        assert!(matches!(e, Error::BackendMismatch { .. }), "{e}");
        let up = Tensor::new(&[], vec![1.0], Backend::Gpu).unwrap();
        let e = ops::softmax_cross_entropy_backward(&on(Backend::Cpu), &SoftmaxCrossEntropy::index(vec![0, 1]), &up)
            .unwrap_err();
        assert!(matches!(e, Error::BackendMismatch { .. }), "{e}");
    }
}
