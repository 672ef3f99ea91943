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
const F32_EXACT: usize = 1 << 24;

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

/// The positives of each row of a softmax cross-entropy's logits `[N, M]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Targets {
    /// One target column per row, `[N]` indices below M: cross-entropy with class indices
    /// (InfoNCE: row i of `a·bᵀ` has its positive at column i).
    Index(Vec<usize>),
    /// A set of positive columns per row (supervised contrastive, SupCon's `L_out`): row i's
    /// loss is the mean over its set of `−log softmax(row i)[p]`. A row with an empty set
    /// (an anchor whose label no other sample has) is left out of the mean.
    Sets(Vec<Vec<usize>>),
}

/// A row-wise softmax cross-entropy: the targets and which logits are left out.
///
/// Entries are left out by rule (`exclude_self`, `excluded`), not by −∞ or huge negative
/// logits: the kernels never see an extreme value (WGSL does not promise IEEE behaviour for
/// infinities), a left-out entry's gradient is exactly 0, and the rule is checked on the host
/// (a positive on a left-out entry is an error, where a −∞ logit would silently give an
/// infinite loss).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SoftmaxCrossEntropy {
    pub targets: Targets,
    /// Leave column i out of row i's softmax (for i < M): InfoNCE or NT-Xent over one batch
    /// against itself, where a sample's similarity to itself is no candidate.
    pub exclude_self: bool,
    /// Columns left out of each row's softmax, one set per row (None: none): pairs that are
    /// neither positive nor negative, such as frames just outside a place's window.
    pub excluded: Option<Vec<Vec<usize>>>,
}

impl SoftmaxCrossEntropy {
    /// One target column per row, nothing excluded.
    pub fn index(targets: Vec<usize>) -> Self {
        SoftmaxCrossEntropy { targets: Targets::Index(targets), exclude_self: false, excluded: None }
    }

    /// A set of positive columns per row, nothing excluded.
    pub fn sets(sets: Vec<Vec<usize>>) -> Self {
        SoftmaxCrossEntropy { targets: Targets::Sets(sets), exclude_self: false, excluded: None }
    }

    /// The same with column i left out of row i.
    pub fn excluding_self(self) -> Self {
        SoftmaxCrossEntropy { exclude_self: true, ..self }
    }

    /// The same with the columns of `sets[i]` left out of row i (`[N]` sets).
    pub fn excluding(self, sets: Vec<Vec<usize>>) -> Self {
        SoftmaxCrossEntropy { excluded: Some(sets), ..self }
    }

    /// Checks the targets against `logits: [N, M]` and lays them out row by row.
    pub fn geom(&self, op: &'static str, logits: &[usize]) -> Result<CeGeom> {
        let (n, m) = rows(op, "logits", logits)?;
        let sets: Vec<&[usize]> = match &self.targets {
            Targets::Index(t) => t.chunks(1).collect(),
            Targets::Sets(s) => s.iter().map(|s| s.as_slice()).collect(),
        };
        if sets.len() != n {
            let kind = if matches!(self.targets, Targets::Index(_)) { "indices" } else { "positive sets" };
            return shape_err(
                op,
                format!("targets must be [{n}] (one per row of logits {logits:?}), got {} {kind}", sets.len()),
            );
        }
        if m >= F32_EXACT {
            return shape_err(op, format!("logits {logits:?} have more than 2^24 columns"));
        }
        let (ex_offsets, ex_cols) = match &self.excluded {
            None => (vec![0; n + 1], Vec::new()),
            Some(ex) => {
                if ex.len() != n {
                    return shape_err(
                        op,
                        format!("excluded must be [{n}] sets (one per row of logits {logits:?}), got {}", ex.len()),
                    );
                }
                let (mut offsets, mut cols) = (vec![0], Vec::new());
                for (i, set) in ex.iter().enumerate() {
                    let mut set = set.clone();
                    set.sort_unstable();
                    if let Some(&c) = set.last().filter(|&&c| c >= m) {
                        return shape_err(
                            op,
                            format!(
                                "excluded column {c} of row {i} is out of range for logits {logits:?} (columns 0..{m})"
                            ),
                        );
                    }
                    if let Some(w) = set.windows(2).find(|w| w[0] == w[1]) {
                        return shape_err(op, format!("column {} appears twice in the excluded set of row {i}", w[0]));
                    }
                    cols.extend(set);
                    offsets.push(cols.len());
                }
                (offsets, cols)
            }
        };
        let left_out = |i: usize, c: usize| ex_cols[ex_offsets[i]..ex_offsets[i + 1]].binary_search(&c).is_ok();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut cols = Vec::new();
        offsets.push(0);
        for (i, set) in sets.iter().enumerate() {
            for (k, &c) in set.iter().enumerate() {
                if c >= m {
                    return shape_err(
                        op,
                        format!("target {c} of row {i} is out of range for logits {logits:?} (columns 0..{m})"),
                    );
                }
                if self.exclude_self && c == i {
                    return shape_err(
                        op,
                        format!("target {c} of row {i} is the excluded self-pair (exclude_self leaves column i out of row i)"),
                    );
                }
                if left_out(i, c) {
                    return shape_err(op, format!("target {c} of row {i} is in the row's excluded set"));
                }
                if set[..k].contains(&c) {
                    return shape_err(op, format!("target {c} appears twice in the positives of row {i}"));
                }
            }
            cols.extend_from_slice(set);
            offsets.push(cols.len());
        }
        let counted = sets.iter().filter(|s| !s.is_empty()).count();
        if counted == 0 {
            return shape_err(op, "no row has a positive, so the mean over rows is empty");
        }
        if cols.len() >= F32_EXACT {
            return shape_err(op, format!("{} positives are more than 2^24", cols.len()));
        }
        Ok(CeGeom { n, m, offsets, cols, exclude_self: self.exclude_self, ex_offsets, ex_cols, counted })
    }
}

/// The checked layout of a [`SoftmaxCrossEntropy`] over logits `[n, m]`: row i's positives
/// are `cols[offsets[i]..offsets[i + 1]]` (distinct, below m, never an excluded entry), its
/// left-out columns `ex_cols[ex_offsets[i]..ex_offsets[i + 1]]` (sorted, distinct, below m).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CeGeom {
    pub n: usize,
    pub m: usize,
    /// `[n + 1]`, non-decreasing, from 0 to `cols.len()`.
    pub offsets: Vec<usize>,
    pub cols: Vec<usize>,
    pub exclude_self: bool,
    /// `[n + 1]`, non-decreasing, from 0 to `ex_cols.len()` (all 0: no sets).
    pub ex_offsets: Vec<usize>,
    pub ex_cols: Vec<usize>,
    /// Rows with at least one positive: the loss is the mean over them.
    pub counted: usize,
}

impl CeGeom {
    /// Row i's positive columns.
    pub fn positives(&self, i: usize) -> &[usize] {
        &self.cols[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Row i's left-out columns beside the self-pair (sorted).
    pub fn excluded(&self, i: usize) -> &[usize] {
        &self.ex_cols[self.ex_offsets[i]..self.ex_offsets[i + 1]]
    }

    /// Whether entry (i, j) takes part in row i's softmax.
    pub fn included(&self, i: usize, j: usize) -> bool {
        !(self.exclude_self && i == j) && self.excluded(i).binary_search(&j).is_err()
    }

    /// Row-major `[n, m]` flags, 1 where an entry takes part and 0 where a set leaves it out
    /// (the self-pair aside), for kernels that read the sets as a mask; None without sets.
    pub fn keep_mask(&self) -> Option<Vec<f32>> {
        if self.ex_cols.is_empty() {
            return None;
        }
        let mut keep = vec![1.0; self.n * self.m];
        for i in 0..self.n {
            for &c in self.excluded(i) {
                keep[i * self.m + c] = 0.0;
            }
        }
        Some(keep)
    }
}

/// The multi-similarity loss (Wang et al., CVPR 2019) over a similarity matrix `[N, M]`:
/// which entries are positives, left out or negatives (as a [`SoftmaxCrossEntropy`]'s
/// targets and exclusions say: a row's included columns that are not its positives are its
/// negatives), and the loss's settings. Row i's loss is
/// `(1/α) log(1 + Σ_{p} e^{−α(S_ip − λ)}) + (1/β) log(1 + Σ_{n} e^{β(S_in − λ)})`
/// over its kept positives p and negatives n; the loss is the mean over rows with positives.
/// With mining ε, a positive is kept only if `S_ip − ε < max_n S_in` and a negative only if
/// `S_in + ε > min_p S_ip` (the paper's hard-pair mining; a row without negatives keeps no
/// positive).
#[derive(Clone, Debug, PartialEq)]
pub struct MultiSimilarity {
    pub pairs: SoftmaxCrossEntropy,
    /// α, the positives' scale (2 in the paper).
    pub alpha: f32,
    /// β, the negatives' scale (50 in the paper).
    pub beta: f32,
    /// λ, the similarity margin both terms are measured from (0.5 for cosines).
    pub base: f32,
    /// ε of the hard-pair mining, in 0..=1 (0.1 in the paper); None: every pair is kept.
    pub mining: Option<f32>,
}

/// A checked [`MultiSimilarity`]: the pairs' layout and each entry's role.
#[derive(Clone, Debug, PartialEq)]
pub struct MsGeom {
    pub ce: CeGeom,
    pub alpha: f32,
    pub beta: f32,
    pub base: f32,
    pub mining: Option<f32>,
}

/// What an entry of a [`MultiSimilarity`]'s matrix is to its row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    LeftOut,
    Positive,
    Negative,
}

impl Role {
    /// The code the kernels read: 0 left out, 1 positive, 2 negative.
    pub fn code(self) -> f32 {
        match self {
            Role::LeftOut => 0.0,
            Role::Positive => 1.0,
            Role::Negative => 2.0,
        }
    }
}

impl MultiSimilarity {
    /// The paper's settings (α 2, β 50, λ 0.5) over `pairs`, with its mining (ε 0.1) or none.
    pub fn paper(pairs: SoftmaxCrossEntropy, mining: bool) -> Self {
        MultiSimilarity { pairs, alpha: 2.0, beta: 50.0, base: 0.5, mining: mining.then_some(0.1) }
    }

    /// Checks the settings and the pairs against `sim: [N, M]`: α, β positive and finite, λ
    /// finite, ε in 0..=1 (a margin on similarities, and beyond 1 the mining's empty-set rule
    /// could not be kept in f32).
    pub fn geom(&self, op: &'static str, sim: &[usize]) -> Result<MsGeom> {
        for (name, v) in [("alpha", self.alpha), ("beta", self.beta)] {
            if !(v.is_finite() && v > 0.0) {
                return shape_err(op, format!("{name} must be finite and > 0 (the paper uses α 2, β 50), got {v}"));
            }
        }
        if !self.base.is_finite() {
            return shape_err(op, format!("the margin λ must be finite (0.5 for cosines), got {}", self.base));
        }
        if let Some(e) = self.mining.filter(|e| !(0.0..=1.0).contains(e)) {
            return shape_err(op, format!("the mining margin ε must be in 0..=1 (the paper uses 0.1), got {e}"));
        }
        let ce = self.pairs.geom(op, sim)?;
        Ok(MsGeom { ce, alpha: self.alpha, beta: self.beta, base: self.base, mining: self.mining })
    }
}

impl MsGeom {
    /// What entry (i, j) is to row i.
    pub fn role(&self, i: usize, j: usize) -> Role {
        if !self.ce.included(i, j) {
            Role::LeftOut
        } else if self.ce.positives(i).contains(&j) {
            Role::Positive
        } else {
            Role::Negative
        }
    }

    /// Every entry's role, row-major `[n, m]` ([`MsGeom::role`] without its search of the
    /// positives).
    pub fn roles(&self) -> Vec<Role> {
        let (n, m) = (self.ce.n, self.ce.m);
        let mut r = vec![Role::LeftOut; n * m];
        for i in 0..n {
            for j in 0..m {
                if self.ce.included(i, j) {
                    r[i * m + j] = Role::Negative;
                }
            }
            for &p in self.ce.positives(i) {
                r[i * m + p] = Role::Positive;
            }
        }
        r
    }
}
