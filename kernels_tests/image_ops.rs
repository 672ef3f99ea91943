//! The image ops (DiffAugment's translation, cutout, brightness + contrast and
//! saturation; patch normalisation; nearest 2× upsampling; L1) and the augmentation
//! policy that draws their parameters.
//!
//! Tolerances, `max|err| ≤ atol + rtol·max|ref|` with the worst element reported:
//! GPU vs CPU atol 1e-5, rtol 1e-4 (the audit's); CPU f32 gradients vs f64 central
//! finite differences atol 1e-5, rtol 1e-4, the direct f64 gradients vs the same
//! differences 1e-9 + 1e-7·max; adjoint identities ⟨Ax, g⟩ = ⟨x, Aᵀg⟩ to 1e-5
//! relative; patch_norm vs SeqSLAM's patch_normalise atol 1e-5, rtol 1e-4; the tape
//! through all of them atol 1e-5, rtol 1e-3 (GPU vs CPU and CPU vs differences).
//! The CPU against the direct loops at every audited case runs in cpu_reference.rs.

mod common;

use common::{assert_rows, cases_of, check_cases, gpu_available};
use loopgan::audit::cases::{make_inputs, OpCase, ReduceKind};
use loopgan::audit::{cases::ImageCase, image};
use loopgan::audit::{compare, compare::widen, eval, Tol};
use loopgan::cpu::direct_image as direct;
use loopgan::tape::Tape;
use loopgan::train::augment::{self, Policy};
use loopgan::{ops, Backend, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BATCH: usize = 2;

fn gpu_matches_cpu(op: &str) {
    if gpu_available() {
        let cases = cases_of(op, BATCH);
        assert!(cases.len() >= 3, "model and awkward {op} cases, got {}", cases.len());
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

#[test]
fn translate_matches_cpu() {
    gpu_matches_cpu("translate");
}

#[test]
fn cutout_matches_cpu() {
    gpu_matches_cpu("cutout");
}

#[test]
fn brightness_contrast_matches_cpu() {
    gpu_matches_cpu("brightness_contrast");
}

#[test]
fn saturation_matches_cpu() {
    gpu_matches_cpu("saturation");
}

#[test]
fn patch_norm_matches_cpu() {
    gpu_matches_cpu("patch_norm");
}

#[test]
fn upsample_nearest2x_matches_cpu() {
    gpu_matches_cpu("upsample_nearest2x");
}

#[test]
fn l1_matches_cpu() {
    if gpu_available() {
        let cases = cases_of("l1", BATCH);
        assert_eq!(cases.len(), 2, "a model-shape and an awkward l1 case");
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

/// The f64 forward of `case` for finite differences: `Σ y·dy`.
fn loss(case: &OpCase, x: &[f64], target: &[f64], dy: &[f64]) -> f64 {
    let y = match case {
        OpCase::Image(c) => image::direct_forward(c, x),
        OpCase::Reduce { f: ReduceKind::L1, .. } => vec![direct::l1(x, target, 1.0).0],
        _ => unreachable!("only the image ops and l1 here"),
    };
    y.iter().zip(dy).map(|(a, b)| a * b).sum()
}

/// The CPU backend's and the direct loops' grad_x of `case` against central differences.
fn check_gradients(case: OpCase, h: f64) {
    let inputs = make_inputs(&case, 42).unwrap();
    let (x, t, dy) = (widen(&inputs.x), widen(&inputs.target), widen(&inputs.grad_y));
    let fd: Vec<f64> = (0..x.len())
        .map(|i| {
            let at = |d: f64| {
                let mut p = x.clone();
                p[i] += d;
                loss(&case, &p, &t, &dy)
            };
            (at(h) - at(-h)) / (2.0 * h)
        })
        .collect();
    let cpu = eval::on_backend(&case, &inputs, Backend::Cpu).unwrap();
    let exact = eval::direct(&case, &inputs).unwrap();
    let get = |o: &[(&str, Vec<f64>)]| o.iter().find(|(n, _)| *n == "grad_x").unwrap().1.clone();
    let got = get(&cpu.iter().map(|(n, v)| (*n, widen(v))).collect::<Vec<_>>());
    let c = compare(&got, &fd, Tol::new(1e-5, 1e-4));
    assert!(c.pass, "{}: CPU backend vs finite differences: {c}", case.describe());
    let c = compare(&get(&exact), &fd, Tol::new(1e-9, 1e-7));
    assert!(c.pass, "{}: direct loops vs finite differences: {c}", case.describe());
    assert!(c.max_abs_expected > 1e-3, "{}: gradient is trivially small", case.describe());
}

fn img(c: ImageCase) -> OpCase {
    OpCase::Image(c)
}

#[test]
fn translate_and_cutout_gradients_match_finite_differences() {
    check_gradients(img(ImageCase::Translate { x: vec![7, 1, 5, 9], shifts: image::shifts(7, 5, 9) }), 1e-4);
    check_gradients(img(ImageCase::Translate { x: vec![1, 2, 3, 4], shifts: vec![(-1, 2)] }), 1e-4);
    check_gradients(img(ImageCase::Cutout { x: vec![6, 2, 5, 3], boxes: image::boxes(6, 5, 3) }), 1e-4);
}

#[test]
fn colour_gradients_match_finite_differences() {
    let (b, c) = (image::brightness(3), image::contrast(3));
    check_gradients(img(ImageCase::BrightnessContrast { x: vec![3, 2, 3, 5], b, c }), 1e-4);
    check_gradients(img(ImageCase::BrightnessContrast { x: vec![1, 1, 1, 1], b: vec![0.2], c: vec![0.6] }), 1e-4);
    check_gradients(img(ImageCase::Saturation { x: vec![5, 3, 2, 3], s: image::saturation_factors(5) }), 1e-4);
    check_gradients(img(ImageCase::Saturation { x: vec![1, 2, 3, 1], s: vec![0.3] }), 1e-4);
}

#[test]
fn patch_norm_gradients_match_finite_differences() {
    check_gradients(img(ImageCase::PatchNorm { x: vec![2, 2, 7, 9], patch: 4, eps: 1e-5 }), 1e-5);
    check_gradients(img(ImageCase::PatchNorm { x: vec![1, 1, 5, 7], patch: 3, eps: 1e-3 }), 1e-5);
    check_gradients(img(ImageCase::PatchNorm { x: vec![2, 1, 3, 4], patch: 8, eps: 1e-5 }), 1e-5);
}

#[test]
fn upsample_gradient_matches_finite_differences() {
    check_gradients(img(ImageCase::UpsampleNearest2x { x: vec![2, 3, 3, 5] }), 1e-4);
    check_gradients(img(ImageCase::UpsampleNearest2x { x: vec![1, 1, 1, 1] }), 1e-4);
}

#[test]
fn l1_gradient_matches_finite_differences_and_is_zero_at_ties() {
    // make_inputs puts exact ties at every 7th element; central differences give 0 there
    let case = OpCase::Reduce { x: vec![3, 4, 7], f: ReduceKind::L1 };
    check_gradients(case.clone(), 1e-5);
    let inputs = make_inputs(&case, 42).unwrap();
    for backend in [Backend::Cpu].into_iter().chain(gpu_available().then_some(Backend::Gpu)) {
        let gx = &eval::on_backend(&case, &inputs, backend).unwrap()[1].1;
        let k = inputs.grad_y[0] / inputs.x.len() as f32;
        for (i, &g) in gx.iter().enumerate() {
            let d = inputs.x[i] - inputs.target[i];
            let want = if d == 0.0 { 0.0 } else { k * d.signum() };
            assert_eq!(g, want, "{backend}: element {i} (a − b = {d})");
        }
        assert!(gx.iter().step_by(7).all(|&g| g == 0.0), "{backend}: ties must have gradient 0");
    }
}

fn rand_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&a, &b)| a as f64 * b as f64).sum()
}

/// Every linear op's backward is its adjoint: ⟨A x, g⟩ = ⟨x, Aᵀ g⟩, on each backend.
#[test]
fn backward_passes_are_the_adjoints() {
    let d = [5usize, 3, 7, 6];
    let n: usize = d.iter().product();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (xv, gv, gup) = (rand_vec(&mut rng, n), rand_vec(&mut rng, n), rand_vec(&mut rng, 4 * n));
    let shifts = image::shifts(5, 7, 6);
    let boxes = image::boxes(5, 7, 6);
    let (c, s) = (image::contrast(5), image::saturation_factors(5));
    let zeros = vec![0.0f32; 5];
    for backend in [Backend::Cpu].into_iter().chain(gpu_available().then_some(Backend::Gpu)) {
        let t = |v: &[f32], shape: &[usize]| Tensor::new(shape, v.to_vec(), backend).unwrap();
        let (x, g, gu) = (t(&xv, &d), t(&gv, &d), t(&gup, &[5, 3, 14, 12]));
        let pairs: Vec<(&str, Tensor, Tensor, &Tensor)> = vec![
            ("translate", ops::translate(&x, &shifts).unwrap(), ops::translate_backward(&g, &shifts).unwrap(), &g),
            ("cutout", ops::cutout(&x, &boxes).unwrap(), ops::cutout_backward(&g, &boxes).unwrap(), &g),
            (
                "contrast",
                ops::brightness_contrast(&x, &zeros, &c).unwrap(),
                ops::brightness_contrast_backward(&g, &c).unwrap(),
                &g,
            ),
            ("saturation", ops::saturation(&x, &s).unwrap(), ops::saturation_backward(&g, &s).unwrap(), &g),
            ("upsample", ops::upsample_nearest2x(&x).unwrap(), ops::upsample_nearest2x_backward(&gu).unwrap(), &gu),
        ];
        for (name, ax, atg, gt) in pairs {
            let (ax, atg, gt) = (ax.to_vec().unwrap(), atg.to_vec().unwrap(), gt.to_vec().unwrap());
            let (lhs, rhs) = (dot(&ax, &gt), dot(&xv, &atg));
            // the bound from one side only, so an infinite ⟨A x, g⟩ cannot widen it
            let c = compare(&[lhs], &[rhs], Tol::new(1e-5, 1e-5));
            assert!(c.pass, "{backend} {name}: ⟨A x, g⟩ {lhs} vs ⟨x, Aᵀ g⟩ {rhs}: {c}");
        }
    }
}

#[test]
fn translation_and_cutout_place_values_where_defined() {
    // one sample 1×3×4: shifting down 1 and left 2 moves x[0, 1] (= 2) to y[1, 0]
    let x = Tensor::from_vec(&[1, 1, 3, 4], (1..=12).map(|v| v as f32).collect()).unwrap();
    let y = ops::translate(&x, &[(1, -2)]).unwrap().to_vec().unwrap();
    assert_eq!(y, vec![0., 0., 0., 0., 3., 4., 0., 0., 7., 8., 0., 0.]);
    let y = ops::cutout(&x, &[(-1, 2, 3, 9)]).unwrap().to_vec().unwrap();
    assert_eq!(y, vec![1., 2., 0., 0., 5., 6., 0., 0., 9., 10., 11., 12.]);
}

/// With eps → 0, patch_norm is SeqSLAM's patch normalisation (a constant cell: 0 in both).
#[test]
fn patch_norm_matches_seqslam_patch_normalise() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for (n, h, w, patch) in [(3usize, 13usize, 21usize, 8usize), (2, 32, 64, 8), (1, 7, 5, 3)] {
        let mut xv = rand_vec(&mut rng, n * h * w);
        // the top-left cell of the first frame constant
        for i in 0..patch.min(h) {
            for j in 0..patch.min(w) {
                xv[i * w + j] = 0.5;
            }
        }
        let want = loopgan::place::seqslam::patch_normalise(&xv, h, w, patch);
        let x = Tensor::from_vec(&[n, 1, h, w], xv).unwrap();
        let got = ops::patch_norm(&x, patch, 1e-12).unwrap().to_vec().unwrap();
        let c = compare(&widen(&got), &widen(&want), Tol::new(1e-5, 1e-4));
        assert!(c.pass, "{n}×{h}×{w} patch {patch}: {c}");
        assert!(got[..patch.min(w)].iter().all(|&v| v == 0.0), "a constant cell becomes 0");
    }
}

fn bits(t: &Tensor) -> Vec<u32> {
    t.to_vec().unwrap().iter().map(|v| v.to_bits()).collect()
}

/// The per-sample means, per-cell statistics and the L1 sum use no float atomics.
#[test]
fn image_reductions_are_deterministic_on_the_gpu() {
    if !gpu_available() {
        return;
    }
    let d = [4usize, 3, 64, 64];
    let n: usize = d.iter().product();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let x = Tensor::new(&d, rand_vec(&mut rng, n), Backend::Gpu).unwrap();
    let t = Tensor::new(&d, rand_vec(&mut rng, n), Backend::Gpu).unwrap();
    let g = Tensor::new(&[], vec![1.0], Backend::Gpu).unwrap();
    let run = || {
        let y = ops::brightness_contrast(&x, &image::brightness(4), &image::contrast(4)).unwrap();
        [
            bits(&y),
            bits(&ops::brightness_contrast_backward(&x, &image::contrast(4)).unwrap()),
            bits(&ops::patch_norm(&x, 8, 1e-5).unwrap()),
            bits(&ops::patch_norm_backward(&x, &t, 8, 1e-5).unwrap()),
            bits(&ops::l1(&x, &t).unwrap()),
            bits(&ops::l1_backward(&x, &t, &g).unwrap()),
        ]
    };
    assert_eq!(run(), run());
}

#[test]
fn bad_arguments_are_clear_errors() {
    let x = Tensor::from_vec(&[2, 1, 3, 3], vec![0.5; 18]).unwrap();
    let msg = |r: loopgan::Result<Tensor>| r.unwrap_err().to_string();
    let m = msg(ops::translate(&x, &[(0, 1)]));
    assert!(m.contains("translate") && m.contains("shifts has 1 entries") && m.contains("one per sample"), "{m}");
    let m = msg(ops::cutout(&x, &[(0, 0, 1, 1); 3]));
    assert!(m.contains("boxes has 3 entries"), "{m}");
    let m = msg(ops::brightness_contrast(&x, &[0.1, 0.2], &[1.0]));
    assert!(m.contains("contrast has 1 entries"), "{m}");
    let m = msg(ops::patch_norm(&x, 8, 0.0));
    assert!(m.contains("eps must be finite and > 0"), "{m}");
    let m = msg(ops::patch_norm(&x, 0, 1e-5));
    assert!(m.contains("patch must be at least 1"), "{m}");
    let flat = Tensor::from_vec(&[2, 9], vec![0.5; 18]).unwrap();
    let m = msg(ops::saturation(&flat, &[1.0, 1.0]));
    assert!(m.contains("[N, C, H, W]") && m.contains("[2, 9]"), "{m}");
    let m = msg(ops::upsample_nearest2x_backward(&x));
    assert!(m.contains("even height and width"), "{m}");
    let m = msg(ops::l1(&x, &flat));
    assert!(m.contains("l1") && m.contains("target"), "{m}");
    if gpu_available() {
        let xg = x.to_backend(Backend::Gpu).unwrap();
        let m = msg(ops::l1(&x, &xg));
        assert!(m.contains("different backends"), "{m}");
    }
}

/// A composite through the tape: l1(patch_norm(upsample(cutout(translate(bc(sat(x)))))), t),
/// the gradients of x and t on the CPU against differences of the f64 loops and on the
/// GPU against the CPU.
#[test]
fn tape_composite_matches_finite_differences_and_gpu() {
    let d = [2usize, 3, 6, 5];
    let n: usize = d.iter().product();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let xv: Vec<f32> = rand_vec(&mut rng, n);
    let tv: Vec<f32> = rand_vec(&mut rng, 4 * n).iter().map(|v| 2.0 * v).collect();
    let (s, b, c) = (vec![1.6, 0.4], vec![0.3, -0.2], vec![1.2, 0.7]);
    let shifts = vec![(1, -1), (-2, 1)];
    let boxes = vec![(2, 1, 3, 2), (-1, 3, 3, 3)];
    let (patch, eps) = (4, 1e-3f32);
    let run = |backend: Backend| {
        let mut tape = Tape::new(backend);
        let x = tape.input_with_grad(Tensor::new(&d, xv.clone(), backend).unwrap());
        let t = tape.input_with_grad(Tensor::new(&[2, 3, 12, 10], tv.clone(), backend).unwrap());
        let y = tape.saturation(x, &s).unwrap();
        let y = tape.brightness_contrast(y, &b, &c).unwrap();
        let y = tape.translate(y, &shifts).unwrap();
        let y = tape.cutout(y, &boxes).unwrap();
        let y = tape.upsample_nearest2x(y).unwrap();
        let y = tape.patch_norm(y, patch, eps).unwrap();
        let loss = tape.l1(y, t).unwrap();
        tape.backward(loss).unwrap();
        (tape.grad(x).unwrap().to_vec().unwrap(), tape.grad(t).unwrap().to_vec().unwrap())
    };
    let f64s = |v: &[f32]| widen(v);
    let forward = |x: &[f64], t: &[f64]| {
        let y = direct::saturation(x, d, &f64s(&s));
        let y = direct::brightness_contrast(&y, d, &f64s(&b), &f64s(&c));
        let y = direct::translate(&y, d, &shifts);
        let y = direct::cutout(&y, d, &boxes);
        let y = direct::upsample_nearest2x(&y, d);
        let y = direct::patch_norm(&y, [2, 3, 12, 10], patch, eps as f64);
        direct::l1(&y, t, 1.0).0
    };
    let (x64, t64) = (widen(&xv), widen(&tv));
    let h = 1e-6;
    let fd_x: Vec<f64> = (0..n)
        .map(|i| {
            let at = |e: f64| {
                let mut p = x64.clone();
                p[i] += e;
                forward(&p, &t64)
            };
            (at(h) - at(-h)) / (2.0 * h)
        })
        .collect();
    let fd_t: Vec<f64> = (0..t64.len())
        .map(|i| {
            let at = |e: f64| {
                let mut p = t64.clone();
                p[i] += e;
                forward(&x64, &p)
            };
            (at(h) - at(-h)) / (2.0 * h)
        })
        .collect();
    let (gx, gt) = run(Backend::Cpu);
    for (name, got, fd) in [("x", &gx, &fd_x), ("t", &gt, &fd_t)] {
        let cmp = compare(&widen(got), fd, Tol::new(1e-5, 1e-3));
        assert!(cmp.pass, "grad {name}: CPU tape vs finite differences: {cmp}");
        assert!(cmp.max_abs_expected > 1e-4, "grad {name} is trivially small");
    }
    if gpu_available() {
        let (ggx, ggt) = run(Backend::Gpu);
        for (name, got, want) in [("x", &ggx, &gx), ("t", &ggt, &gt)] {
            let cmp = compare(&widen(got), &widen(want), Tol::new(1e-5, 1e-3));
            assert!(cmp.pass, "grad {name}: GPU tape vs CPU tape: {cmp}");
        }
    }
}

#[test]
fn policy_parse_errors_name_the_valid_policies() {
    for bad in ["colour", "translation,zoom", "", "color,,cutout", "none,color", "cutout,cutout"] {
        let e = Policy::parse(bad).unwrap_err().to_string();
        assert!(e.contains("color, translation, cutout") && e.contains("none"), "{bad:?}: {e}");
        assert!(e.contains(&format!("{bad:?}")), "the message names the input: {e}");
    }
    assert!(Policy::parse("translation,zoom").unwrap_err().to_string().contains("unknown name \"zoom\""));
}

#[test]
fn policy_round_trips_through_its_string() {
    assert_eq!(Policy::parse("none").unwrap(), Policy::NONE);
    assert_eq!(Policy::parse(" cutout , color,translation ").unwrap(), Policy::ALL);
    assert_eq!(Policy::ALL.to_string(), "color,translation,cutout");
    assert_eq!(Policy::NONE.to_string(), "none");
    for s in
        ["color", "translation", "cutout", "translation,cutout", "color,cutout", "color,translation,cutout", "none"]
    {
        let p: Policy = s.parse().unwrap();
        assert_eq!(p.to_string(), s);
        assert_eq!(Policy::parse(&p.to_string()).unwrap(), p);
    }
    assert!(Policy::NONE.is_none() && !Policy::ALL.is_none());
}

/// The same seed gives the same parameters and the same augmented batch; another seed differs.
#[test]
fn same_seed_gives_the_same_augmentation() {
    let d = [4usize, 3, 16, 24];
    let xv = rand_vec(&mut ChaCha8Rng::seed_from_u64(1), d.iter().product());
    let run = |seed: u64| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tape = Tape::new(Backend::Cpu);
        let x = tape.input(Tensor::from_vec(&d, xv.clone()).unwrap());
        let y = augment::apply(&mut tape, x, &Policy::ALL, &mut rng).unwrap();
        let again = augment::draw(&Policy::ALL, &d, &mut rng).unwrap();
        let y = tape.value(y).to_vec().unwrap();
        (y, again)
    };
    let (a, b, other) = (run(7), run(7), run(8));
    assert_eq!(a.0, b.0, "same seed, same augmented batch");
    assert_eq!(a.1, b.1, "same seed, same next draw");
    assert_ne!(a.0, other.0, "another seed gives another augmentation");
    assert_ne!(a.0, xv, "the batch was changed");
}

#[test]
fn drawn_parameters_follow_diffaugment() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (n, h, w) = (500usize, 32usize, 64usize);
    let d = augment::draw(&Policy::ALL, &[n, 1, h, w], &mut rng).unwrap();
    assert!(d.saturation.is_none(), "saturation is the identity on one channel");
    let (b, c) = d.brightness_contrast.unwrap();
    assert!(b.iter().all(|v| (-0.5..0.5).contains(v)) && c.iter().all(|v| (0.5..1.5).contains(v)));
    let shifts = d.shifts.unwrap();
    // ⌊32/8 + ½⌋ = 4 rows, ⌊64/8 + ½⌋ = 8 columns, every value reached
    for (r, get) in [(4, 0usize), (8, 1)] {
        let vals: std::collections::BTreeSet<i32> = shifts.iter().map(|s| if get == 0 { s.0 } else { s.1 }).collect();
        assert_eq!(vals, (-r..=r).collect(), "shift range ±{r}");
    }
    let boxes = d.boxes.unwrap();
    assert!(boxes.iter().all(|&(y0, x0, hh, ww)| hh == 16
        && ww == 32
        && (-8..=h as i32 - 8).contains(&y0)
        && (-16..=w as i32 - 16).contains(&x0)));
    let d3 = augment::draw(&Policy::parse("color").unwrap(), &[n, 3, h, w], &mut rng).unwrap();
    assert!(d3.saturation.unwrap().iter().all(|v| (0.0..2.0).contains(v)));
    assert!(d3.shifts.is_none() && d3.boxes.is_none());
    assert!(augment::draw(&Policy::ALL, &[2, 64], &mut rng).is_err(), "needs [N, C, H, W]");
}

#[test]
fn policy_none_returns_the_input() {
    let mut tape = Tape::new(Backend::Cpu);
    let x = tape.input(Tensor::from_vec(&[1, 1, 2, 2], vec![1.0; 4]).unwrap());
    let y = augment::apply(&mut tape, x, &Policy::NONE, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
    assert_eq!(x, y);
}
