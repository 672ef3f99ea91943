//! Audited cases of the image ops (DiffAugment's augmentations, patch normalisation,
//! nearest 2× upsampling), with their explicit per-sample parameters, run on a
//! backend through `ops` or through the f64 loops of [`crate::cpu::direct_image`].
//!
//! The parameters are made from the batch size by fixed rules that reach every
//! branch: shifts of 0, ±1, past the edge and of a whole frame; boxes inside,
//! across a corner, outside and empty; contrast and saturation 1 (identity) and away from it.

use super::cases::{ImageCase, Inputs, Outputs};
use crate::cpu::direct_image as direct;
use crate::ops;
use crate::tensor::{Backend, Tensor};
use crate::Result;

/// Forward (`y`) and backward (`grad_x`) of `case` on `backend`.
pub fn on_backend(case: &ImageCase, inp: &Inputs, backend: Backend) -> Result<Outputs<f32>> {
    let x = Tensor::new(case.x(), inp.x.clone(), backend)?;
    let (y, gx) = match case {
        ImageCase::Translate { shifts, .. } => {
            let y = ops::translate(&x, shifts)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::translate_backward(&g, shifts)?)
        }
        ImageCase::Cutout { boxes, .. } => {
            let y = ops::cutout(&x, boxes)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::cutout_backward(&g, boxes)?)
        }
        ImageCase::BrightnessContrast { b, c, .. } => {
            let y = ops::brightness_contrast(&x, b, c)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::brightness_contrast_backward(&g, c)?)
        }
        ImageCase::Saturation { s, .. } => {
            let y = ops::saturation(&x, s)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::saturation_backward(&g, s)?)
        }
        ImageCase::PatchNorm { patch, eps, .. } => {
            let y = ops::patch_norm(&x, *patch, *eps)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::patch_norm_backward(&x, &g, *patch, *eps)?)
        }
        ImageCase::UpsampleNearest2x { .. } => {
            let y = ops::upsample_nearest2x(&x)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::upsample_nearest2x_backward(&g)?)
        }
    };
    let v = Tensor::to_vec_many(&[&y, &gx])?;
    Ok(vec![("y", v[0].clone()), ("grad_x", v[1].clone())])
}

/// The forward of `case` through the f64 loops (finite differences perturb `x`).
pub fn direct_forward(case: &ImageCase, x: &[f64]) -> Vec<f64> {
    let d = case.dims();
    let w = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<f64>>();
    match case {
        ImageCase::Translate { shifts, .. } => direct::translate(x, d, shifts),
        ImageCase::Cutout { boxes, .. } => direct::cutout(x, d, boxes),
        ImageCase::BrightnessContrast { b, c, .. } => direct::brightness_contrast(x, d, &w(b), &w(c)),
        ImageCase::Saturation { s, .. } => direct::saturation(x, d, &w(s)),
        ImageCase::PatchNorm { patch, eps, .. } => direct::patch_norm(x, d, *patch, *eps as f64),
        ImageCase::UpsampleNearest2x { .. } => direct::upsample_nearest2x(x, d),
    }
}

/// Forward and backward of `case` through the f64 loops.
pub fn direct(case: &ImageCase, inp: &Inputs) -> Outputs<f64> {
    let d = case.dims();
    let w = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<f64>>();
    let (x, g) = (w(&inp.x), w(&inp.grad_y));
    let gx = match case {
        ImageCase::Translate { shifts, .. } => direct::translate_backward(&g, d, shifts),
        ImageCase::Cutout { boxes, .. } => direct::cutout(&g, d, boxes),
        ImageCase::BrightnessContrast { c, .. } => direct::brightness_contrast_backward(&g, d, &w(c)),
        ImageCase::Saturation { s, .. } => direct::saturation_backward(&g, d, &w(s)),
        ImageCase::PatchNorm { patch, eps, .. } => direct::patch_norm_backward(&x, &g, d, *patch, *eps as f64),
        ImageCase::UpsampleNearest2x { .. } => direct::upsample_nearest2x_backward(&g, d),
    };
    vec![("y", direct_forward(case, &x)), ("grad_x", gx)]
}

/// Per-sample shifts for an `h × w` frame: 0, small, up to DiffAugment's ±H/8, past it,
/// and (from the sixth sample on) a whole frame.
pub fn shifts(n: usize, h: usize, w: usize) -> Vec<(i32, i32)> {
    let (h, w) = (h as i32, w as i32);
    let pattern = [(0, 0), (1, -1), (-(h / 8).max(1), w / 8), (h / 8 + 1, -(w / 8) - 2), (-2, 3), (h, 0), (0, -w - 3)];
    (0..n).map(|i| pattern[i % pattern.len()]).collect()
}

/// Per-sample cutout boxes for an `h × w` frame: DiffAugment's half-size square inside,
/// across the top-left and the bottom-right corners, outside, empty, and the whole frame.
pub fn boxes(n: usize, h: usize, w: usize) -> Vec<(i32, i32, usize, usize)> {
    let (hh, ww) = (h.div_ceil(2), w.div_ceil(2));
    let (hi, wi) = (h as i32, w as i32);
    let pattern = [
        (hi / 4, wi / 4, hh, ww),
        (-(hh as i32) / 2, -(ww as i32) / 2, hh, ww),
        (hi - hh as i32 / 2, wi - 1, hh, ww),
        (hi + 2, 0, hh, ww),
        (1, 1, 0, ww),
        (0, 0, h, w),
    ];
    (0..n).map(|i| pattern[i % pattern.len()]).collect()
}

/// Per-sample values cycling through `pattern`.
fn cycle(n: usize, pattern: &[f32]) -> Vec<f32> {
    (0..n).map(|i| pattern[i % pattern.len()]).collect()
}

/// Brightness in DiffAugment's range U(−0.5, 0.5), with 0.
pub fn brightness(n: usize) -> Vec<f32> {
    cycle(n, &[0.37, -0.5, 0.0, 0.12, -0.21])
}

/// Contrast in DiffAugment's range U(0.5, 1.5), with 1 (identity).
pub fn contrast(n: usize) -> Vec<f32> {
    cycle(n, &[1.3, 0.5, 1.0, 0.77, 1.49])
}

/// Saturation in DiffAugment's range U(0, 2), with 0 (grey) and 1 (identity).
pub fn saturation_factors(n: usize) -> Vec<f32> {
    cycle(n, &[1.7, 0.0, 1.0, 0.35, 1.99])
}

/// The cases at the model's shapes (3×64×64 and the 1×32×64 Nordland frames) at batch
/// `n`, and awkward ones: batch 1, odd H and W, 1×1 spatial, sizes that are not
/// multiples of the workgroup size, edge cells of patch normalisation smaller than
/// the patch (and a patch larger than the frame).
pub fn cases(n: usize) -> Vec<(String, ImageCase)> {
    let mut v = Vec::new();
    for (c, h, w) in [(3usize, 64usize, 64usize), (1, 32, 64)] {
        let tag = format!("{c}x{h}x{w}");
        let x = vec![n, c, h, w];
        v.push((format!("translate {tag}"), ImageCase::Translate { x: x.clone(), shifts: shifts(n, h, w) }));
        v.push((format!("cutout {tag}"), ImageCase::Cutout { x: x.clone(), boxes: boxes(n, h, w) }));
        v.push((
            format!("bright+contrast {tag}"),
            ImageCase::BrightnessContrast { x: x.clone(), b: brightness(n), c: contrast(n) },
        ));
        if c == 3 {
            v.push((format!("saturation {tag}"), ImageCase::Saturation { x: x.clone(), s: saturation_factors(n) }));
        }
        v.push((format!("patch_norm 8 {tag}"), ImageCase::PatchNorm { x, patch: 8, eps: 1e-5 }));
    }
    v.push(("upsample dec 1x32x64".into(), ImageCase::UpsampleNearest2x { x: vec![n, 64, 8, 16] }));
    let awkward = |x: [usize; 4]| x.to_vec();
    v.extend([
        ("translate odd batch1".into(), ImageCase::Translate { x: awkward([1, 2, 7, 5]), shifts: vec![(3, -4)] }),
        ("translate every shift".into(), ImageCase::Translate { x: awkward([7, 1, 5, 9]), shifts: shifts(7, 5, 9) }),
        ("cutout odd every box".into(), ImageCase::Cutout { x: awkward([6, 2, 7, 5]), boxes: boxes(6, 7, 5) }),
        ("cutout batch1 corner".into(), ImageCase::Cutout { x: awkward([1, 3, 9, 11]), boxes: vec![(-2, 7, 5, 6)] }),
        (
            "bright+contrast odd".into(),
            ImageCase::BrightnessContrast { x: awkward([5, 3, 7, 5]), b: brightness(5), c: contrast(5) },
        ),
        (
            "bright+contrast 1x1".into(),
            ImageCase::BrightnessContrast { x: awkward([3, 2, 1, 1]), b: brightness(3), c: contrast(3) },
        ),
        (
            "bright+contrast many".into(),
            ImageCase::BrightnessContrast { x: awkward([1, 1, 37, 29]), b: vec![-0.3], c: vec![0.6] },
        ),
        ("saturation odd".into(), ImageCase::Saturation { x: awkward([5, 3, 5, 7]), s: saturation_factors(5) }),
        ("saturation c2 batch1".into(), ImageCase::Saturation { x: awkward([1, 2, 3, 3]), s: vec![1.4] }),
        ("patch_norm 8 edges".into(), ImageCase::PatchNorm { x: awkward([2, 3, 13, 21]), patch: 8, eps: 1e-5 }),
        ("patch_norm 3 thin cells".into(), ImageCase::PatchNorm { x: awkward([1, 2, 7, 8]), patch: 3, eps: 1e-3 }),
        ("patch_norm > frame".into(), ImageCase::PatchNorm { x: awkward([3, 1, 5, 6]), patch: 16, eps: 1e-5 }),
        ("upsample odd".into(), ImageCase::UpsampleNearest2x { x: awkward([1, 3, 5, 7]) }),
        ("upsample 1x1".into(), ImageCase::UpsampleNearest2x { x: awkward([2, 5, 1, 1]) }),
        ("upsample thin".into(), ImageCase::UpsampleNearest2x { x: awkward([3, 2, 9, 1]) }),
    ]);
    v
}
