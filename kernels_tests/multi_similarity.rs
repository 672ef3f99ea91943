//! The multi-similarity loss over a similarity matrix: GPU against CPU at every audited
//! case, gradients against finite differences, a value worked by hand with the mining's
//! decisions, the empty-set rules, the tape, and its refusals.
//!
//! Tolerances, `max|err| ≤ atol + rtol·max|ref|` with the worst element reported: GPU vs
//! CPU atol 1e-5, rtol 1e-4 (the audit's); CPU f32 gradients vs f64 central differences
//! atol 1e-5, rtol 1e-4, the direct f64 gradients vs the same differences 1e-9 + 1e-7·max;
//! the hand-worked value 1e-6 relative. The CPU against the direct loops at every audited
//! case runs in cpu_reference.rs.

mod common;

use common::{assert_rows, cases_of, central_differences, check_cases, check_contrastive_gradients, gpu_available};
use loopgan::audit::cases::ContrastiveCase;
use loopgan::audit::compare::widen;
use loopgan::audit::contrastive::window_sets;
use loopgan::audit::{compare, contrastive, Tol};
use loopgan::cpu::direct;
use loopgan::cpu::direct_contrastive as dc;
use loopgan::ops::{MultiSimilarity, SoftmaxCrossEntropy};
use loopgan::shape::L2_NORMALIZE_EPS;
use loopgan::tape::Tape;
use loopgan::{ops, Backend, Error, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn backends() -> Vec<Backend> {
    [Backend::Cpu].into_iter().chain(gpu_available().then_some(Backend::Gpu)).collect()
}

fn rand_vec(seed: u64, n: usize, scale: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0) * scale).collect()
}

/// The loss and its gradient (upstream `up`) on `backend`.
fn run(backend: Backend, x: &[f32], shape: [usize; 2], p: &MultiSimilarity, up: f32) -> (f32, Vec<f32>) {
    let xt = Tensor::new(&shape, x.to_vec(), backend).unwrap();
    let y = ops::multi_similarity(&xt, p).unwrap();
    let dx = ops::multi_similarity_backward(&xt, p, &Tensor::new(&[], vec![up], backend).unwrap()).unwrap();
    assert_eq!((y.shape(), dx.shape()), (&[][..], &shape[..]), "{backend}: output shapes");
    (y.to_vec().unwrap()[0], dx.to_vec().unwrap())
}

#[test]
fn multi_similarity_matches_cpu() {
    common::poison_pool();
    let cases = cases_of("multi_similarity", 2);
    assert!(cases.len() >= 7, "place-window and awkward multi_similarity cases, got {}", cases.len());
    if gpu_available() {
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

/// The CPU backend's and the direct loops' gradients of the case against central
/// differences of the direct forward (random cosines: no pair sits within h of a mining
/// threshold, where the loss has a step).
#[test]
fn gradient_matches_finite_differences() {
    common::poison_pool();
    let (pos, ex) = window_sets(9, 11, 1, 4);
    let labels = [0usize, 1, 0, 2, 1, 0, 3];
    let cases = [
        ([9, 11], MultiSimilarity::paper(SoftmaxCrossEntropy::sets(pos.clone()).excluding(ex.clone()), false)),
        ([9, 11], MultiSimilarity::paper(SoftmaxCrossEntropy::sets(pos).excluding(ex), true)),
        (
            [7, 7],
            MultiSimilarity::paper(
                SoftmaxCrossEntropy::sets(contrastive::same_label_sets(&labels)).excluding_self(),
                true,
            ),
        ),
        ([3, 130], MultiSimilarity::paper(SoftmaxCrossEntropy::index(vec![129, 64, 0]), false)),
    ];
    for (shape, p) in cases {
        check_contrastive_gradients(
            ContrastiveCase::MultiSimilarity { sim: shape.to_vec(), p, amp: 1.0, offset: 0.0 },
            1e-6,
        );
    }
}

/// Two rows worked by hand at α 2, β 50, λ 0.5, ε 0.1. Row 0 (positive 0.9; negatives 0.2,
/// 0.6) is easy: its positive is not below the hardest negative + ε, no negative is above
/// its positive − ε, so nothing is mined and its loss is log 1 + log 1 = 0. Row 1 (positive
/// 0.3; negatives 0.5, −0.2) keeps its positive and the negative 0.5:
/// `½ log(1 + e^{0.4}) + (1/50) log 2`. Without mining every pair counts.
#[test]
fn a_value_worked_by_hand_and_the_mining_decisions() {
    common::poison_pool();
    let x = [0.9f32, 0.2, 0.6, 0.3, 0.5, -0.2];
    let pairs = SoftmaxCrossEntropy::index(vec![0, 0]);
    let mined = MultiSimilarity::paper(pairs.clone(), true);
    let row1 = 0.5 * (1.0 + 0.4f64.exp()).ln() + 2f64.ln() / 50.0;
    let want = row1 / 2.0;
    let all = MultiSimilarity::paper(pairs, false);
    let lse = |z: &[f64]| (1.0 + z.iter().map(|v| v.exp()).sum::<f64>()).ln();
    let unmined =
        ((lse(&[-0.8]) / 2.0 + lse(&[-15.0, 5.0]) / 50.0) + (lse(&[0.4]) / 2.0 + lse(&[0.0, -35.0]) / 50.0)) / 2.0;
    for backend in backends() {
        let (loss, dx) = run(backend, &x, [2, 3], &mined, 1.0);
        assert!((loss as f64 - want).abs() <= 1e-6 * want, "{backend}: mined loss {loss} against {want}");
        assert_eq!(&dx[..3], &[0.0; 3], "{backend}: an easy row is not mined");
        assert_eq!(dx[5], 0.0, "{backend}: the easy negative −0.2 is not mined");
        // ∂/∂S_10 = −e^{0.4}/(1 + e^{0.4}) / 2 rows; ∂/∂S_11 = e^0/(1 + e^0) / 2 rows
        let (d0, d1) = (-(0.4f64.exp() / (1.0 + 0.4f64.exp())) / 2.0, 0.25);
        assert!((dx[3] as f64 - d0).abs() < 1e-6 && (dx[4] as f64 - d1).abs() < 1e-6, "{backend}: {dx:?}");
        let (loss, dx) = run(backend, &x, [2, 3], &all, 1.0);
        assert!((loss as f64 - unmined).abs() <= 1e-6 * unmined, "{backend}: unmined {loss} against {unmined}");
        assert!(dx.iter().all(|&v| v != 0.0), "{backend}: without mining every pair has a gradient: {dx:?}");
    }
}

/// With mining, a row without negatives keeps no positive (loss 0, but counted in the
/// mean); a row without positives is left out of the mean with gradient 0; entries left
/// out never reach the loss, on each backend.
#[test]
fn empty_sets_and_left_out_entries() {
    common::poison_pool();
    let (n, m) = (3, 70);
    let x = rand_vec(5, n * m, 1.0);
    let ex = vec![vec![3, 66], (0..m).filter(|&j| j != 9).collect(), vec![]];
    let sets = vec![vec![65], vec![9], vec![]];
    let mined = MultiSimilarity::paper(SoftmaxCrossEntropy::sets(sets.clone()).excluding(ex.clone()), true);
    for backend in backends() {
        let (loss, dx) = run(backend, &x, [n, m], &mined, 1.0);
        assert!(dx[m..].iter().all(|&v| v == 0.0), "{backend}: rows 1 and 2 have gradient 0");
        let only0 =
            MultiSimilarity::paper(SoftmaxCrossEntropy::sets(vec![vec![65]]).excluding(vec![ex[0].clone()]), true);
        let (alone, _) = run(backend, &x[..m], [1, m], &only0, 1.0);
        assert!(
            (loss - alone / 2.0).abs() <= 1e-6 * alone.abs(),
            "{backend}: {loss} is not row 0's {alone} over 2 rows"
        );
        let mut y = x.clone();
        ex[0].iter().for_each(|&c| y[c] = 0.99);
        y[m..m + 9].fill(0.99);
        assert_eq!(run(backend, &y, [n, m], &mined, 1.0).0, loss, "{backend}: a left-out entry reached the loss");
    }
}

#[test]
fn results_are_deterministic_and_independent_of_the_thread_count() {
    common::poison_pool();
    let (pos, ex) = window_sets(33, 33, 1, 4);
    let p = MultiSimilarity::paper(SoftmaxCrossEntropy::sets(pos).excluding(ex), true);
    let x = rand_vec(9, 33 * 33, 1.0);
    let bits = |b: Backend| {
        let (l, d) = run(b, &x, [33, 33], &p, 1.0);
        std::iter::once(l).chain(d).map(f32::to_bits).collect::<Vec<u32>>()
    };
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| bits(Backend::Cpu));
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap().install(|| bits(Backend::Cpu));
    assert!(one == three, "the CPU results depend on the thread count");
    if gpu_available() {
        assert!(bits(Backend::Gpu) == bits(Backend::Gpu), "the GPU results differ between runs");
    }
}

/// On the tape: descriptors xa `[5, 13]`, xb `[7, 13]` to unit length, their cosines
/// (`similarity` at temperature 1), the mined loss; the gradients of xa and xb against
/// finite differences of the same loss in f64, and GPU against CPU.
#[test]
fn on_the_tape_through_normalised_cosines() {
    common::poison_pool();
    let (xa, xb) = (rand_vec(11, 5 * 13, 1.0), rand_vec(12, 7 * 13, 1.0));
    let p = MultiSimilarity::paper(
        SoftmaxCrossEntropy::sets(vec![vec![0, 5], vec![1], vec![], vec![2, 3, 4], vec![6]]),
        true,
    );
    let tape_run = |backend: Backend| {
        let mut t = Tape::new(backend);
        let a = t.input_with_grad(Tensor::new(&[5, 13], xa.clone(), backend).unwrap());
        let b = t.input_with_grad(Tensor::new(&[7, 13], xb.clone(), backend).unwrap());
        let (za, zb) = (t.l2_normalize(a, L2_NORMALIZE_EPS).unwrap(), t.l2_normalize(b, L2_NORMALIZE_EPS).unwrap());
        let s = t.similarity(za, zb, 1.0).unwrap();
        let loss = t.multi_similarity(s, &p).unwrap();
        let v = t.item(loss).unwrap();
        t.backward(loss).unwrap();
        (v, [t.grad(a).unwrap().to_vec().unwrap(), t.grad(b).unwrap().to_vec().unwrap()])
    };
    let g = p.geom("t", &[5, 7]).unwrap();
    let f64_loss = |a: &[f64], b: &[f64]| {
        let (za, zb) = (dc::l2_normalize(a, 13, 1e-12), dc::l2_normalize(b, 13, 1e-12));
        dc::multi_similarity(&direct::linear(&za, &zb, None, 5, 13, 7), &g, 1.0).0
    };
    let (v, grads) = tape_run(Backend::Cpu);
    let (a, b) = (widen(&xa), widen(&xb));
    let exact = f64_loss(&a, &b);
    assert!((v as f64 - exact).abs() <= 1e-5 + 1e-5 * exact.abs(), "loss {v} vs f64 {exact}");
    let fa = central_differences(&a, 1e-6, |a| f64_loss(a, &b));
    let fb = central_differences(&b, 1e-6, |b| f64_loss(&a, b));
    for (name, got, fd) in [("xa", &grads[0], fa), ("xb", &grads[1], fb)] {
        let c = compare(&widen(got), &fd, Tol::new(1e-5, 1e-3));
        assert!(c.pass && c.max_abs_expected > 1e-3, "{name}: tape vs finite differences: {c}");
    }
    if gpu_available() {
        let (vg, gg) = tape_run(Backend::Gpu);
        assert!((vg - v).abs() <= 1e-5 + 1e-4 * v.abs(), "loss gpu {vg} vs cpu {v}");
        assert_eq!(gg.len(), grads.len(), "one gradient per input");
        for (got, want) in gg.iter().zip(&grads) {
            let c = compare(&widen(got), &widen(want), Tol::new(1e-5, 1e-3));
            assert!(c.pass, "gpu vs cpu: {c}");
        }
    }
}

fn shape_error(e: Error, words: &[&str]) {
    let msg = e.to_string();
    assert!(matches!(&e, Error::Shape { op: "multi_similarity", .. }), "{msg}");
    for w in words {
        assert!(msg.contains(w), "`{w}` missing from: {msg}");
    }
}

/// Settings that cannot be computed, bad pairs, and a wrong upstream shape are refused
/// before anything runs, on each backend.
#[test]
fn bad_settings_and_pairs_are_refused() {
    common::poison_pool();
    let base = MultiSimilarity::paper(SoftmaxCrossEntropy::index(vec![0, 1, 2]), true);
    for backend in backends() {
        let x = Tensor::new(&[3, 4], vec![0.5; 12], backend).unwrap();
        let ms = |p: MultiSimilarity| ops::multi_similarity(&x, &p).unwrap_err();
        shape_error(ms(MultiSimilarity { alpha: 0.0, ..base.clone() }), &["alpha", "> 0", "got 0"]);
        shape_error(ms(MultiSimilarity { beta: f32::NAN, ..base.clone() }), &["beta", "finite"]);
        shape_error(ms(MultiSimilarity { base: f32::INFINITY, ..base.clone() }), &["λ", "finite"]);
        shape_error(ms(MultiSimilarity { mining: Some(1.5), ..base.clone() }), &["ε", "0..=1", "1.5"]);
        shape_error(ms(MultiSimilarity { mining: Some(-0.1), ..base.clone() }), &["ε", "0..=1"]);
        shape_error(
            ms(MultiSimilarity::paper(SoftmaxCrossEntropy::index(vec![0, 4, 1]), false)),
            &["target 4 of row 1", "0..4"],
        );
        let e = ops::multi_similarity_backward(&x, &base, &Tensor::new(&[1], vec![1.0], backend).unwrap()).unwrap_err();
        assert!(e.to_string().contains("upstream gradient"), "{e}");
    }
}
