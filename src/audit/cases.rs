//! The audited cases: an op with its parameters and shapes, and seeded inputs.
//!
//! Inputs are scaled so outputs and gradients are of order one (weights by
//! 1/√fan-in, upstream gradients by 1/√(terms summed)), so one relative
//! tolerance fits every layer size.

pub use super::contrastive::ContrastiveCase;
use crate::shape::{Conv2d, ConvGeom, ConvTranspose2d, Mode};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// An op and its parameters.
#[derive(Clone, Debug)]
pub enum OpCase {
    /// x `[N, C_in, H, W]`, weight `[C_out, C_in, kh, kw]`.
    Conv2d { x: Vec<usize>, weight: Vec<usize>, bias: bool, p: Conv2d },
    /// x `[N, C_in, H, W]`, weight `[C_in, C_out, kh, kw]`.
    ConvTranspose2d { x: Vec<usize>, weight: Vec<usize>, bias: bool, p: ConvTranspose2d },
    /// x `[N, C, H, W]`; `offset` is added to x (a large mean tests the variance).
    BatchNorm2d { x: Vec<usize>, eps: f32, momentum: f32, mode: Mode, offset: f32 },
    /// Any shape.
    LeakyRelu { x: Vec<usize>, slope: f32 },
    /// x `[N, in]`, weight `[out, in]`.
    Linear { x: Vec<usize>, weight: Vec<usize>, bias: bool },
    /// tanh or sigmoid over any shape (gradients from the output).
    Unary { x: Vec<usize>, f: Unary },
    /// A loss or reduction to a scalar over any shape.
    Reduce { x: Vec<usize>, f: ReduceKind },
    /// `steps` optimizer steps on a parameter of `len` values with a fixed gradient.
    Optimizer { len: usize, adam: bool, steps: i32 },
    /// Augmentation, patch normalisation and upsampling (run by [`super::image`]).
    Image(ImageCase),
    /// L2 normalisation and softmax cross-entropy (run by [`super::contrastive`]).
    Contrastive(ContrastiveCase),
}

/// Elementwise functions audited through [`OpCase::Unary`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unary {
    Tanh,
    Sigmoid,
}

/// Reductions audited through [`OpCase::Reduce`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReduceKind {
    Sum,
    Mean,
    Mse,
    BceWithLogits,
    L1,
}

/// Hyper-parameters of the audited optimizer steps.
pub const OPT_LR: f32 = 0.01;
pub const OPT_WEIGHT_DECAY: f32 = 0.1;

impl OpCase {
    /// The op's name as in golden files: `conv2d`, `conv_transpose2d`, `batch_norm2d`, `leaky_relu`.
    pub fn op_name(&self) -> &'static str {
        match self {
            OpCase::Conv2d { .. } => "conv2d",
            OpCase::ConvTranspose2d { .. } => "conv_transpose2d",
            OpCase::BatchNorm2d { .. } => "batch_norm2d",
            OpCase::LeakyRelu { .. } => "leaky_relu",
            OpCase::Linear { .. } => "linear",
            OpCase::Unary { f: Unary::Tanh, .. } => "tanh",
            OpCase::Unary { f: Unary::Sigmoid, .. } => "sigmoid",
            OpCase::Reduce { f: ReduceKind::Sum, .. } => "sum",
            OpCase::Reduce { f: ReduceKind::Mean, .. } => "mean",
            OpCase::Reduce { f: ReduceKind::Mse, .. } => "mse",
            OpCase::Reduce { f: ReduceKind::BceWithLogits, .. } => "bce_with_logits",
            OpCase::Reduce { f: ReduceKind::L1, .. } => "l1",
            OpCase::Image(c) => c.op_name(),
            OpCase::Contrastive(c) => c.op_name(),
            OpCase::Optimizer { adam: true, .. } => "adam",
            OpCase::Optimizer { adam: false, .. } => "sgd",
        }
    }

    /// A short description of shapes and parameters for the audit table.
    pub fn describe(&self) -> String {
        match self {
            OpCase::Conv2d { x, weight, bias, p } => {
                format!("x{x:?} w{weight:?} s{} p{}{}", p.stride, p.padding, if *bias { " +b" } else { "" })
            }
            OpCase::ConvTranspose2d { x, weight, bias, p } => format!(
                "x{x:?} w{weight:?} s{} p{} op{}{}",
                p.stride,
                p.padding,
                p.output_padding,
                if *bias { " +b" } else { "" }
            ),
            OpCase::BatchNorm2d { x, mode, offset, .. } => {
                format!(
                    "x{x:?} {}{}",
                    if *mode == Mode::Train { "train" } else { "eval" },
                    if *offset != 0.0 { format!(" mean~{offset}") } else { String::new() }
                )
            }
            OpCase::LeakyRelu { x, slope } => format!("x{x:?} slope {slope}"),
            OpCase::Linear { x, weight, bias } => format!("x{x:?} w{weight:?}{}", if *bias { " +b" } else { "" }),
            OpCase::Unary { x, .. } | OpCase::Reduce { x, .. } => format!("x{x:?}"),
            OpCase::Optimizer { len, steps, .. } => {
                format!("{len} values, {steps} steps, lr {OPT_LR}, weight decay {OPT_WEIGHT_DECAY}")
            }
            OpCase::Image(c) => c.describe(),
            OpCase::Contrastive(c) => c.describe(),
        }
    }
}

/// An op's inputs (those it does not use are empty).
#[derive(Clone, Debug, Default)]
pub struct Inputs {
    pub x: Vec<f32>,
    pub weight: Vec<f32>,
    pub bias: Option<Vec<f32>>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub grad_y: Vec<f32>,
    /// Loss targets, same shape as x.
    pub target: Vec<f32>,
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0) * scale).collect()
}

fn numel(s: &[usize]) -> usize {
    s.iter().product()
}

/// Seeded inputs for `case`; fails only if the case's shapes are invalid.
pub fn make_inputs(case: &OpCase, seed: u64) -> crate::Result<Inputs> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok(match case {
        OpCase::Conv2d { x, weight, bias, p } => {
            let g = ConvGeom::conv2d(x, weight, None, p)?;
            conv_inputs(&mut rng, &g, x, weight, bias.then_some(g.c_out), numel(&g.out_shape()), g.k() as f32)
        }
        OpCase::ConvTranspose2d { x, weight, bias, p } => {
            let g = ConvGeom::conv_transpose2d(x, weight, None, p)?;
            // each output of a transposed conv sums about c_in·kh·kw / stride² terms
            let fan_in = ((g.c_out * g.kh * g.kw) as f32 / (g.stride * g.stride) as f32).max(1.0);
            conv_inputs(&mut rng, &g, x, weight, bias.then_some(g.c_in), numel(&g.image_shape()), fan_in)
        }
        OpCase::BatchNorm2d { x, offset, .. } => {
            let c = x[1];
            let mut xv = uniform(&mut rng, numel(x), 2.0);
            xv.iter_mut().for_each(|v| *v += offset);
            Inputs {
                x: xv,
                weight: (0..c).map(|_| 1.0 + rng.gen_range(-0.5f32..0.5)).collect(),
                bias: Some(uniform(&mut rng, c, 0.5)),
                running_mean: (0..c).map(|_| offset + rng.gen_range(-0.5f32..0.5)).collect(),
                running_var: (0..c).map(|_| rng.gen_range(0.5f32..2.0)).collect(),
                grad_y: uniform(&mut rng, numel(x), 1.0),
                target: Vec::new(),
            }
        }
        OpCase::LeakyRelu { x, .. } => {
            let mut xv = uniform(&mut rng, numel(x), 1.0);
            // exact zeros pin the derivative at 0
            for v in xv.iter_mut().step_by(7) {
                *v = 0.0;
            }
            Inputs { x: xv, grad_y: uniform(&mut rng, numel(x), 1.0), ..Default::default() }
        }
        OpCase::Linear { x, weight, bias } => {
            let (n, i, o) = (x[0], x[1], weight[0]);
            Inputs {
                x: uniform(&mut rng, n * i, 1.0),
                weight: uniform(&mut rng, o * i, (3.0 / i as f32).sqrt()),
                bias: bias.then(|| uniform(&mut rng, o, 0.5)),
                grad_y: uniform(&mut rng, n * o, (3.0 / n as f32).sqrt()),
                ..Default::default()
            }
        }
        OpCase::Unary { x, .. } => Inputs {
            x: uniform(&mut rng, numel(x), 3.0),
            grad_y: uniform(&mut rng, numel(x), 1.0),
            ..Default::default()
        },
        OpCase::Reduce { x, f } => {
            let mut target = uniform(&mut rng, numel(x), 1.0);
            if *f == ReduceKind::BceWithLogits {
                target.iter_mut().for_each(|t| *t = (*t + 1.0) / 2.0);
            }
            // logits up to ±30 exercise the stable form
            let scale = if *f == ReduceKind::BceWithLogits { 30.0 } else { 1.0 };
            let xv = uniform(&mut rng, numel(x), scale);
            if *f == ReduceKind::L1 {
                // exact ties pin the gradient at a = b to 0
                for i in (0..numel(x)).step_by(7) {
                    target[i] = xv[i];
                }
            }
            Inputs { x: xv, grad_y: vec![rng.gen_range(0.5f32..2.0)], target, ..Default::default() }
        }
        OpCase::Optimizer { len, .. } => {
            Inputs { x: uniform(&mut rng, *len, 1.0), grad_y: uniform(&mut rng, *len, 1.0), ..Default::default() }
        }
        OpCase::Image(c) => c.make_inputs(&mut rng),
        OpCase::Contrastive(c) => c.make_inputs(&mut rng),
    })
}

/// `bias_len`: the bias's length when the case has one; `y_len`: the output's length;
/// `fan_in`: terms summed per output.
fn conv_inputs(
    rng: &mut ChaCha8Rng,
    g: &ConvGeom,
    x: &[usize],
    w: &[usize],
    bias_len: Option<usize>,
    y_len: usize,
    fan_in: f32,
) -> Inputs {
    let sqrt3 = 3f32.sqrt();
    let terms = (g.n * g.ho * g.wo).max(1) as f32;
    Inputs {
        x: uniform(rng, numel(x), 1.0),
        weight: uniform(rng, numel(w), sqrt3 / fan_in.sqrt()),
        bias: bias_len.map(|c| uniform(rng, c, 0.5)),
        grad_y: uniform(rng, y_len, 3f32.sqrt() / terms.sqrt().max(1.0)),
        ..Default::default()
    }
}

/// A conv2d case: x `[N, C_in, H, W]`, a `k×k` kernel to `c_out` channels, stride `s`, padding `p`.
pub fn conv(x: [usize; 4], c_out: usize, k: usize, s: usize, p: usize, bias: bool) -> OpCase {
    OpCase::Conv2d { x: x.to_vec(), weight: vec![c_out, x[1], k, k], bias, p: Conv2d::new(s, p) }
}

/// A conv_transpose2d case: x `[N, C_in, H, W]`, a `k×k` kernel to `c_out` channels.
pub fn convt(x: [usize; 4], c_out: usize, k: usize, s: usize, p: usize, op: usize, bias: bool) -> OpCase {
    OpCase::ConvTranspose2d { x: x.to_vec(), weight: vec![x[1], c_out, k, k], bias, p: ConvTranspose2d::new(s, p, op) }
}

fn bn(x: Vec<usize>, mode: Mode, offset: f32) -> OpCase {
    OpCase::BatchNorm2d { x, eps: 1e-5, momentum: 0.1, mode, offset }
}

/// The model's layers (the paper's generator and discriminator, base 64) at batch `n`:
/// the 3×64×64 paper size and the 1×32×64 Nordland frames.
pub fn model_cases(n: usize) -> Vec<(String, OpCase)> {
    let mut v = Vec::new();
    let w = 64;
    for (c, h, wd) in [(3usize, 64usize, 64usize), (1, 32, 64)] {
        let tag = format!("{c}x{h}x{wd}");
        let chans = [c, w, 2 * w, 4 * w, 8 * w];
        for i in 0..4 {
            let (hi, wi) = (h >> i, wd >> i);
            v.push((format!("enc{} {tag}", i + 1), conv([n, chans[i], hi, wi], chans[i + 1], 4, 2, 1, false)));
        }
        for i in (0..4).rev() {
            let (hi, wi) = (h >> (i + 1), wd >> (i + 1));
            let name = if i == 0 { "out".to_string() } else { format!("dec{}", 4 - i) };
            v.push((format!("{name} {tag}"), convt([n, chans[i + 1], hi, wi], chans[i], 4, 2, 1, 0, i == 0)));
        }
        if c == 3 {
            for (i, &ch) in chans.iter().enumerate().skip(2) {
                let x = vec![n, ch, h >> i, wd >> i];
                v.push((format!("bn enc{} {tag}", i), bn(x.clone(), Mode::Train, 0.0)));
                v.push((format!("lrelu enc{} {tag}", i), OpCase::LeakyRelu { x, slope: 0.2 }));
            }
            v.push((format!("bn eval {tag}"), bn(vec![n, 4 * w, h / 8, wd / 8], Mode::Eval, 0.0)));
            v.push((format!("relu dec {tag}"), OpCase::LeakyRelu { x: vec![n, 2 * w, h / 4, wd / 4], slope: 0.0 }));
            v.push((format!("tanh out {tag}"), OpCase::Unary { x: vec![n, c, h, wd], f: Unary::Tanh }));
            v.push((format!("mse cycle {tag}"), OpCase::Reduce { x: vec![n, c, h, wd], f: ReduceKind::Mse }));
            v.push((format!("bce logit {tag}"), OpCase::Reduce { x: vec![n, 1], f: ReduceKind::BceWithLogits }));
            v.push((format!("l1 {tag}"), OpCase::Reduce { x: vec![n, c, h, wd], f: ReduceKind::L1 }));
        }
        let flat = 8 * w * (h / 16) * (wd / 16);
        v.push((format!("fc1 {tag}"), OpCase::Linear { x: vec![n, flat], weight: vec![512, flat], bias: true }));
        v.push((format!("fc2 {tag}"), OpCase::Linear { x: vec![n, 512], weight: vec![1, 512], bias: true }));
    }
    v
}

/// Awkward shapes: odd sizes, batch 1, stride 2 with padding 0, 1×1 spatial, channel
/// counts that are not multiples of 4 or of the workgroup size, a large batch-norm mean.
pub fn awkward_cases() -> Vec<(String, OpCase)> {
    vec![
        ("conv odd k3 s1 p1".into(), conv([2, 3, 7, 5], 5, 3, 1, 1, true)),
        ("conv batch1 s2 p0".into(), conv([1, 5, 9, 11], 7, 3, 2, 0, false)),
        ("conv 1x1 spatial".into(), conv([3, 6, 1, 1], 9, 1, 1, 0, true)),
        ("conv k4 s2 p1 odd".into(), conv([2, 13, 9, 7], 19, 4, 2, 1, true)),
        ("conv k5 s3 p2".into(), conv([2, 3, 11, 13], 6, 5, 3, 2, false)),
        ("conv k2 s1 p0 c1".into(), conv([3, 1, 6, 5], 1, 2, 1, 0, true)),
        ("convT k3 s2 p0 op1".into(), convt([1, 3, 5, 3], 2, 3, 2, 0, 1, false)),
        ("convT k4 s2 p1 odd".into(), convt([2, 7, 3, 5], 5, 4, 2, 1, 0, true)),
        ("convT k3 s1 p1".into(), convt([2, 5, 6, 7], 3, 3, 1, 1, 0, true)),
        ("convT k5 s3 p1 op2".into(), convt([1, 3, 4, 3], 6, 5, 3, 1, 2, false)),
        ("convT 1x1 input".into(), convt([3, 9, 1, 1], 5, 4, 2, 1, 0, true)),
        ("bn odd batch1".into(), bn(vec![1, 3, 5, 7], Mode::Train, 0.0)),
        ("bn 1x1 spatial".into(), bn(vec![5, 6, 1, 1], Mode::Train, 0.0)),
        ("bn mean 1000".into(), bn(vec![4, 5, 9, 7], Mode::Train, 1000.0)),
        ("bn many values mean 1000".into(), bn(vec![16, 3, 32, 32], Mode::Train, 1000.0)),
        ("bn eval odd".into(), bn(vec![3, 7, 3, 5], Mode::Eval, 0.0)),
        ("lrelu odd".into(), OpCase::LeakyRelu { x: vec![3, 5, 7, 11], slope: 0.2 }),
        ("lrelu slope 0.01 1-D".into(), OpCase::LeakyRelu { x: vec![1000], slope: 0.01 }),
        ("relu".into(), OpCase::LeakyRelu { x: vec![2, 3, 5, 5], slope: 0.0 }),
        ("linear odd".into(), OpCase::Linear { x: vec![3, 37], weight: vec![5, 37], bias: true }),
        ("linear batch1 no bias".into(), OpCase::Linear { x: vec![1, 9], weight: vec![13, 9], bias: false }),
        ("tanh odd".into(), OpCase::Unary { x: vec![3, 5, 7], f: Unary::Tanh }),
        ("sigmoid odd".into(), OpCase::Unary { x: vec![1001], f: Unary::Sigmoid }),
        ("sum odd".into(), OpCase::Reduce { x: vec![3, 7, 11], f: ReduceKind::Sum }),
        ("mean many".into(), OpCase::Reduce { x: vec![5, 4099], f: ReduceKind::Mean }),
        ("mse odd".into(), OpCase::Reduce { x: vec![2, 3, 9, 7], f: ReduceKind::Mse }),
        ("bce logits ±30".into(), OpCase::Reduce { x: vec![37], f: ReduceKind::BceWithLogits }),
        ("l1 odd ties".into(), OpCase::Reduce { x: vec![3, 5, 7, 11], f: ReduceKind::L1 }),
        ("adam 3 steps".into(), OpCase::Optimizer { len: 1037, adam: true, steps: 3 }),
        ("sgd 2 steps".into(), OpCase::Optimizer { len: 301, adam: false, steps: 2 }),
    ]
}

/// Named results, in the names golden files use (`y`, `grad_x`, `grad_weight`,
/// `grad_bias`, `new_running_mean`, `new_running_var`).
pub type Outputs<T> = Vec<(&'static str, Vec<T>)>;

/// An image op, its input shape `x: [N, C, H, W]` and its parameters.
#[derive(Clone, Debug)]
pub enum ImageCase {
    Translate { x: Vec<usize>, shifts: Vec<(i32, i32)> },
    Cutout { x: Vec<usize>, boxes: Vec<(i32, i32, usize, usize)> },
    BrightnessContrast { x: Vec<usize>, b: Vec<f32>, c: Vec<f32> },
    Saturation { x: Vec<usize>, s: Vec<f32> },
    PatchNorm { x: Vec<usize>, patch: usize, eps: f32 },
    UpsampleNearest2x { x: Vec<usize> },
}

impl ImageCase {
    /// The op's name, as the tape method: `translate`, `cutout`, `brightness_contrast`, ….
    pub fn op_name(&self) -> &'static str {
        match self {
            ImageCase::Translate { .. } => "translate",
            ImageCase::Cutout { .. } => "cutout",
            ImageCase::BrightnessContrast { .. } => "brightness_contrast",
            ImageCase::Saturation { .. } => "saturation",
            ImageCase::PatchNorm { .. } => "patch_norm",
            ImageCase::UpsampleNearest2x { .. } => "upsample_nearest2x",
        }
    }

    /// The input shape.
    pub fn x(&self) -> &[usize] {
        match self {
            ImageCase::Translate { x, .. }
            | ImageCase::Cutout { x, .. }
            | ImageCase::BrightnessContrast { x, .. }
            | ImageCase::Saturation { x, .. }
            | ImageCase::PatchNorm { x, .. }
            | ImageCase::UpsampleNearest2x { x } => x,
        }
    }

    /// Shapes and parameters for the audit table.
    pub fn describe(&self) -> String {
        let x = self.x();
        match self {
            ImageCase::Translate { shifts, .. } => format!("x{x:?} (dy,dx) {shifts:?}"),
            ImageCase::Cutout { boxes, .. } => format!("x{x:?} (y0,x0,h,w) {boxes:?}"),
            ImageCase::BrightnessContrast { b, c, .. } => format!("x{x:?} b {b:?} c {c:?}"),
            ImageCase::Saturation { s, .. } => format!("x{x:?} s {s:?}"),
            ImageCase::PatchNorm { patch, eps, .. } => format!("x{x:?} patch {patch} eps {eps:e}"),
            ImageCase::UpsampleNearest2x { .. } => format!("x{x:?}"),
        }
    }

    /// The output's length.
    fn y_len(&self) -> usize {
        let n: usize = self.x().iter().product();
        if matches!(self, ImageCase::UpsampleNearest2x { .. }) {
            4 * n
        } else {
            n
        }
    }

    /// Seeded inputs: x ~ U(−1, 1) + 0.3 (an offset the colour ops must carry through)
    /// and an upstream gradient ~ U(−1, 1).
    pub fn make_inputs(&self, rng: &mut ChaCha8Rng) -> Inputs {
        let n: usize = self.x().iter().product();
        Inputs {
            x: (0..n).map(|_| rng.gen_range(-1.0f32..1.0) + 0.3).collect(),
            grad_y: (0..self.y_len()).map(|_| rng.gen_range(-1.0f32..1.0)).collect(),
            ..Default::default()
        }
    }

    pub(super) fn dims(&self) -> [usize; 4] {
        let x = self.x();
        [x[0], x[1], x[2], x[3]]
    }
}
