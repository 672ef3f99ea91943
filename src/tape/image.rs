//! Image ops on the tape: DiffAugment's augmentations (translation, cutout,
//! brightness + contrast, saturation), patch normalisation, nearest 2× upsampling,
//! and the L1 distance between images.
//!
//! They are recorded as one [`Op::Image`](super::Op) variant so the shared op enum
//! grows by one entry; each keeps its explicit per-sample parameters for backward.

use super::{Op, Tape, Var};
use crate::error::Result;
use crate::ops;
use crate::tensor::Tensor;

/// The vars an image op reads, as `&` or `&mut` references (one list for both).
macro_rules! image_inputs {
    ($op:expr) => {
        match $op {
            ImageOp::L1 { a, b } => vec![a, b],
            ImageOp::Translate { x, .. }
            | ImageOp::Cutout { x, .. }
            | ImageOp::BrightnessContrast { x, .. }
            | ImageOp::Saturation { x, .. }
            | ImageOp::PatchNorm { x, .. }
            | ImageOp::UpsampleNearest2x { x } => vec![x],
        }
    };
}

/// A recorded image op and what its backward needs.
pub(crate) enum ImageOp {
    Translate { x: Var, shifts: Vec<(i32, i32)> },
    Cutout { x: Var, boxes: Vec<(i32, i32, usize, usize)> },
    BrightnessContrast { x: Var, contrast: Vec<f32> },
    Saturation { x: Var, s: Vec<f32> },
    PatchNorm { x: Var, patch: usize, eps: f32 },
    UpsampleNearest2x { x: Var },
    L1 { a: Var, b: Var },
}

impl ImageOp {
    /// The vars this op reads.
    pub(crate) fn input_refs(&self) -> Vec<&Var> {
        image_inputs!(self)
    }

    /// The vars this op reads, to renumber them.
    pub(crate) fn inputs_mut(&mut self) -> Vec<&mut Var> {
        image_inputs!(self)
    }

    /// The gradients of the inputs `need` accepts, given the upstream `g`.
    pub(crate) fn backward(&self, tape: &Tape, g: Tensor, need: &dyn Fn(&Var) -> bool) -> Result<Vec<(Var, Tensor)>> {
        Ok(match self {
            ImageOp::Translate { x, shifts } => vec![(*x, ops::translate_backward(&g, shifts)?)],
            ImageOp::Cutout { x, boxes } => vec![(*x, ops::cutout_backward(&g, boxes)?)],
            ImageOp::BrightnessContrast { x, contrast } => {
                vec![(*x, ops::brightness_contrast_backward(&g, contrast)?)]
            }
            ImageOp::Saturation { x, s } => vec![(*x, ops::saturation_backward(&g, s)?)],
            ImageOp::PatchNorm { x, patch, eps } => {
                vec![(*x, ops::patch_norm_backward(&tape.value(*x), &g, *patch, *eps)?)]
            }
            ImageOp::UpsampleNearest2x { x } => vec![(*x, ops::upsample_nearest2x_backward(&g)?)],
            ImageOp::L1 { a, b } => {
                let da = ops::l1_backward(&tape.value(*a), &tape.value(*b), &g)?;
                let mut v = Vec::new();
                if need(b) {
                    v.push((*b, ops::scale(&da, -1.0)?));
                }
                if need(a) {
                    v.push((*a, da));
                }
                v
            }
        })
    }
}

impl Tape<'_> {
    fn push_image(&mut self, y: Tensor, op: ImageOp) -> Var {
        self.push(y, Op::Image(op))
    }

    /// Translation per sample with zero fill (DiffAugment): `y[n,c,i,j] = x[n,c,i−dy,j−dx]`,
    /// 0 outside the frame; x: `[N, C, H, W]`, `shifts`: one `(dy, dx)` per sample.
    pub fn translate(&mut self, x: Var, shifts: &[(i32, i32)]) -> Result<Var> {
        let y = ops::translate(&self.value(x), shifts)?;
        Ok(self.push_image(y, ImageOp::Translate { x, shifts: shifts.to_vec() }))
    }

    /// Cutout per sample: x: `[N, C, H, W]` times a mask that is 0 inside the box
    /// `(y0, x0, hh, ww)` (clipped to the frame) and 1 elsewhere; one box per sample.
    pub fn cutout(&mut self, x: Var, boxes: &[(i32, i32, usize, usize)]) -> Result<Var> {
        let y = ops::cutout(&self.value(x), boxes)?;
        Ok(self.push_image(y, ImageOp::Cutout { x, boxes: boxes.to_vec() }))
    }

    /// Brightness `b` then contrast `c` per sample: `y = c_n·(x − m_n) + m_n + b_n`,
    /// `m_n` the mean of sample n of x: `[N, C, H, W]` over (C, H, W).
    pub fn brightness_contrast(&mut self, x: Var, b: &[f32], c: &[f32]) -> Result<Var> {
        let y = ops::brightness_contrast(&self.value(x), b, c)?;
        Ok(self.push_image(y, ImageOp::BrightnessContrast { x, contrast: c.to_vec() }))
    }

    /// Saturation per sample: `y = s_n·(x − μ) + μ`, μ the mean over the channels of each
    /// pixel of x: `[N, C, H, W]`.
    pub fn saturation(&mut self, x: Var, s: &[f32]) -> Result<Var> {
        let y = ops::saturation(&self.value(x), s)?;
        Ok(self.push_image(y, ImageOp::Saturation { x, s: s.to_vec() }))
    }

    /// Patch normalisation of x: `[N, C, H, W]`: each `patch × patch` cell of each plane
    /// (edge cells smaller) to `(x − μ)/sqrt(σ² + eps)`; `eps > 0`.
    pub fn patch_norm(&mut self, x: Var, patch: usize, eps: f32) -> Result<Var> {
        let y = ops::patch_norm(&self.value(x), patch, eps)?;
        Ok(self.push_image(y, ImageOp::PatchNorm { x, patch, eps }))
    }

    /// Nearest-neighbour 2× upsampling: `[N, C, H, W] → [N, C, 2H, 2W]`.
    pub fn upsample_nearest2x(&mut self, x: Var) -> Result<Var> {
        let y = ops::upsample_nearest2x(&self.value(x))?;
        Ok(self.push_image(y, ImageOp::UpsampleNearest2x { x }))
    }

    /// `mean(|a − b|)` over all elements → `[]` (gradient `sign(a − b)/N`, 0 where a = b).
    pub fn l1(&mut self, a: Var, b: Var) -> Result<Var> {
        let y = ops::l1(&self.value(a), &self.value(b))?;
        Ok(self.push_image(y, ImageOp::L1 { a, b }))
    }
}
