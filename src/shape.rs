//! Op parameters and the output-shape arithmetic, written once for both backends.
//!
//! A transposed convolution is the adjoint of a convolution, so one geometry,
//! [`ConvGeom`], describes both: its "image" side is the convolution's input
//! (the transposed convolution's output) and its "out" side the convolution's
//! output (the transposed convolution's input). Every backend then needs only
//! three conv primitives: forward, backward-data (the stride-skipping gather)
//! and backward-filter.

use crate::error::{shape_err, Error, Result};

/// 2-D convolution parameters (PyTorch `Conv2d`, symmetric stride/padding).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2d {
    pub stride: usize,
    pub padding: usize,
    /// Only 1 is supported; anything else is [`Error::Unsupported`].
    pub dilation: usize,
    /// Only 1 is supported; anything else is [`Error::Unsupported`].
    pub groups: usize,
}

impl Conv2d {
    /// Stride and padding, dilation 1, groups 1.
    pub fn new(stride: usize, padding: usize) -> Self {
        Conv2d { stride, padding, dilation: 1, groups: 1 }
    }
}

impl Default for Conv2d {
    fn default() -> Self {
        Conv2d::new(1, 0)
    }
}

/// 2-D transposed convolution parameters (PyTorch `ConvTranspose2d`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTranspose2d {
    pub stride: usize,
    pub padding: usize,
    /// Extra rows/columns on the bottom/right of the output; must be < stride.
    pub output_padding: usize,
    /// Only 1 is supported.
    pub dilation: usize,
    /// Only 1 is supported.
    pub groups: usize,
}

impl ConvTranspose2d {
    /// Stride, padding and output padding, dilation 1, groups 1.
    pub fn new(stride: usize, padding: usize, output_padding: usize) -> Self {
        ConvTranspose2d { stride, padding, output_padding, dilation: 1, groups: 1 }
    }
}

impl Default for ConvTranspose2d {
    fn default() -> Self {
        ConvTranspose2d::new(1, 0, 0)
    }
}

/// Geometry of a convolution `image [n, c_in, h, w] → out [n, c_out, ho, wo]`
/// with weight `[c_out, c_in, kh, kw]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub padding: usize,
    pub ho: usize,
    pub wo: usize,
}

fn dims4(op: &'static str, what: &str, s: &[usize]) -> Result<[usize; 4]> {
    match s {
        [a, b, c, d] => Ok([*a, *b, *c, *d]),
        _ => shape_err(op, format!("{what} must be 4-D, got shape {s:?}")),
    }
}

fn unsupported(op: &'static str, stride: usize, dilation: usize, groups: usize) -> Result<()> {
    if dilation != 1 {
        return Err(Error::Unsupported {
            op,
            what: format!("dilation {dilation}"),
            hint: "only dilation 1 is implemented",
        });
    }
    if groups != 1 {
        return Err(Error::Unsupported { op, what: format!("groups {groups}"), hint: "only groups 1 is implemented" });
    }
    if stride == 0 {
        return Err(Error::Unsupported { op, what: "stride 0".into(), hint: "stride must be at least 1" });
    }
    Ok(())
}

fn check_bias(op: &'static str, bias: Option<&[usize]>, c: usize) -> Result<()> {
    match bias {
        Some(b) if b != [c] => shape_err(op, format!("bias must have shape [{c}], got {b:?}")),
        _ => Ok(()),
    }
}

impl ConvGeom {
    /// Geometry of `conv2d(x, weight)`; x: `[N, C_in, H, W]`, weight: `[C_out, C_in, kh, kw]`,
    /// bias: `[C_out]`.
    pub fn conv2d(x: &[usize], weight: &[usize], bias: Option<&[usize]>, p: &Conv2d) -> Result<Self> {
        const OP: &str = "conv2d";
        unsupported(OP, p.stride, p.dilation, p.groups)?;
        let [n, c_in, h, w] = dims4(OP, "input x", x)?;
        let [c_out, wc_in, kh, kw] = dims4(OP, "weight", weight)?;
        if wc_in != c_in {
            return shape_err(OP, format!("input x {x:?} has {c_in} channels but weight {weight:?} expects {wc_in}"));
        }
        check_bias(OP, bias, c_out)?;
        let (ph, pw) = (h + 2 * p.padding, w + 2 * p.padding);
        if kh == 0 || kw == 0 || kh > ph || kw > pw || n == 0 || c_in == 0 || c_out == 0 {
            return shape_err(
                OP,
                format!("kernel {kh}x{kw} does not fit input x {x:?} with padding {} (weight {weight:?})", p.padding),
            );
        }
        Ok(ConvGeom {
            n,
            c_in,
            h,
            w,
            c_out,
            kh,
            kw,
            stride: p.stride,
            padding: p.padding,
            ho: (ph - kh) / p.stride + 1,
            wo: (pw - kw) / p.stride + 1,
        })
    }

    /// Geometry of `conv_transpose2d(x, weight)` as the adjoint convolution;
    /// x: `[N, C_in, H, W]`, weight: `[C_in, C_out, kh, kw]`, bias: `[C_out]`.
    /// The transposed convolution's output `[N, C_out, (H−1)·s − 2p + kh + op, …]`
    /// is the returned geometry's image side.
    pub fn conv_transpose2d(
        x: &[usize],
        weight: &[usize],
        bias: Option<&[usize]>,
        p: &ConvTranspose2d,
    ) -> Result<Self> {
        const OP: &str = "conv_transpose2d";
        unsupported(OP, p.stride, p.dilation, p.groups)?;
        let [n, c_in, h, w] = dims4(OP, "input x", x)?;
        let [wc_in, c_out, kh, kw] = dims4(OP, "weight", weight)?;
        if wc_in != c_in {
            return shape_err(OP, format!("input x {x:?} has {c_in} channels but weight {weight:?} expects {wc_in}"));
        }
        check_bias(OP, bias, c_out)?;
        if p.output_padding >= p.stride {
            return Err(Error::Unsupported {
                op: OP,
                what: format!("output_padding {} with stride {}", p.output_padding, p.stride),
                hint: "output_padding must be smaller than stride",
            });
        }
        let full = |i: usize, k: usize| (i.max(1) - 1) * p.stride + k + p.output_padding;
        let (fh, fw) = (full(h, kh), full(w, kw));
        if n == 0
            || c_in == 0
            || c_out == 0
            || h == 0
            || w == 0
            || kh == 0
            || kw == 0
            || fh <= 2 * p.padding
            || fw <= 2 * p.padding
        {
            return shape_err(
                OP,
                format!(
                    "input x {x:?} with weight {weight:?}, stride {}, padding {} gives an empty output",
                    p.stride, p.padding
                ),
            );
        }
        Ok(ConvGeom {
            n,
            c_in: c_out,
            h: fh - 2 * p.padding,
            w: fw - 2 * p.padding,
            c_out: c_in,
            kh,
            kw,
            stride: p.stride,
            padding: p.padding,
            ho: h,
            wo: w,
        })
    }

    /// Image-side shape `[n, c_in, h, w]`.
    pub fn image_shape(&self) -> Vec<usize> {
        vec![self.n, self.c_in, self.h, self.w]
    }

    /// Out-side shape `[n, c_out, ho, wo]`.
    pub fn out_shape(&self) -> Vec<usize> {
        vec![self.n, self.c_out, self.ho, self.wo]
    }

    /// Weight shape in convolution layout `[c_out, c_in, kh, kw]`.
    pub fn weight_shape(&self) -> Vec<usize> {
        vec![self.c_out, self.c_in, self.kh, self.kw]
    }

    /// GEMM reduction length of the forward pass, `c_in·kh·kw`.
    pub fn k(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Multiply-adds of one forward pass (backward-data and backward-filter have the same).
    pub fn macs(&self) -> usize {
        self.n * self.ho * self.wo * self.c_out * self.k()
    }
}

/// Batch-norm parameters (PyTorch `BatchNorm2d`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchNorm2d {
    pub eps: f32,
    pub momentum: f32,
}

impl Default for BatchNorm2d {
    fn default() -> Self {
        BatchNorm2d { eps: 1e-5, momentum: 0.1 }
    }
}

/// Whether batch norm uses batch statistics (and updates the running ones) or the running ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Train,
    Eval,
}

/// Geometry of batch norm over `x: [n, c, h, w]` viewed as `[n, c, hw]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BnGeom {
    pub n: usize,
    pub c: usize,
    pub hw: usize,
}

impl BnGeom {
    /// Checks x: `[N, C, H, W]` against per-channel parameters of shape `[C]`.
    pub fn new(x: &[usize], params: &[(&str, &[usize])], mode: Mode) -> Result<Self> {
        const OP: &str = "batch_norm2d";
        let [n, c, h, w] = dims4(OP, "input x", x)?;
        for (name, s) in params {
            if *s != [c] {
                return shape_err(OP, format!("{name} must have shape [{c}] for input x {x:?}, got {s:?}"));
            }
        }
        let g = BnGeom { n, c, hw: h * w };
        if mode == Mode::Train && g.count() < 2 {
            return shape_err(OP, format!("training mode needs more than one value per channel, input x is {x:?}"));
        }
        if g.count() == 0 || c == 0 {
            return shape_err(OP, format!("input x {x:?} is empty"));
        }
        Ok(g)
    }

    /// Values per channel, `n·hw`.
    pub fn count(&self) -> usize {
        self.n * self.hw
    }
}

/// Adam hyper-parameters and the step's bias corrections.
#[derive(Clone, Copy, Debug)]
pub struct AdamStep {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// L2 penalty added to the gradient (PyTorch `Adam(weight_decay=…)`).
    pub weight_decay: f32,
    /// `1 − β1^t` and `1 − β2^t` for the step number t ≥ 1.
    pub bias1: f32,
    pub bias2: f32,
}

/// Values the GPU receives as f32 (column indices, row offsets) must stay below this to be
/// exact.
pub(crate) const F32_EXACT: usize = 1 << 24;

/// Default `eps` of [`crate::ops::l2_normalize`], PyTorch's `F.normalize` default.
pub const L2_NORMALIZE_EPS: f32 = 1e-12;

/// `(N, D)` of a row-wise op's `[N, D]` input, both at least 1.
pub fn rows(op: &'static str, what: &str, s: &[usize]) -> Result<(usize, usize)> {
    match s {
        [n, d] if *n > 0 && *d > 0 => {
            if n.checked_mul(*d).is_none_or(|len| len > u32::MAX as usize) {
                return shape_err(op, format!("{what} {s:?} has 2^32 values or more"));
            }
            Ok((*n, *d))
        }
        [_, _] => shape_err(op, format!("{what} {s:?} is empty")),
        _ => shape_err(op, format!("{what} must be 2-D [N, D], got shape {s:?}")),
    }
}

/// Checks row-wise L2 normalisation of `x: [N, D]` with `eps`; returns `(N, D)`.
pub fn l2_normalize(op: &'static str, x: &[usize], eps: f32) -> Result<(usize, usize)> {
    if !(eps > 0.0 && eps.is_finite()) {
        return shape_err(
            op,
            format!(
                "eps must be finite and > 0 (PyTorch's default is 1e-12), got {eps}: a zero row would divide by zero"
            ),
        );
    }
    rows(op, "input x", x)
}
