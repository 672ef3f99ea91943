//! Differentiable augmentation of discriminator inputs (DiffAugment, Zhao et al.
//! NeurIPS 2020): a [`Policy`] parsed from `color,translation,cutout` (or `none`),
//! per-sample parameters drawn from a caller-owned seeded rng ([`draw`]), and their
//! application on the tape ([`Draw::apply`]), in DiffAugment's order colour →
//! translation → cutout.
//!
//! DiffAugment's parameters, for images in [−1, 1] (`x: [N, C, H, W]`):
//! - colour: brightness `b ~ U(−0.5, 0.5)`, saturation `s ~ U(0, 2)` (C > 1 only; for one
//!   channel it is the identity), contrast `c ~ U(0.5, 1.5)` about the sample's mean.
//!   DiffAugment applies brightness, saturation, contrast in that order; saturation keeps
//!   each pixel's channel mean, hence the sample mean, so that is exactly saturation
//!   followed by [`Tape::brightness_contrast`], which is what runs here;
//! - translation: integer shifts uniform in `[−r, r]`, `r = ⌊H/8 + ½⌋` rows and
//!   `⌊W/8 + ½⌋` columns, zero fill;
//! - cutout: a box of `⌊H/2 + ½⌋ × ⌊W/2 + ½⌋` centred uniformly (DiffAugment's offsets,
//!   `0..H + 1 − hh mod 2`), clipped to the frame.

use crate::error::{Error, Result};
use crate::tape::{Tape, Var};
use rand::Rng;
use std::fmt;
use std::str::FromStr;

/// Which augmentations run; as text (flags, checkpoints) `none` or e.g. `color,translation,cutout`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Policy {
    pub color: bool,
    pub translation: bool,
    pub cutout: bool,
}

impl Policy {
    /// The names a policy string is made of, in the order they are applied.
    pub const NAMES: [&'static str; 3] = ["color", "translation", "cutout"];

    /// DiffAugment's full policy, `color,translation,cutout`.
    pub const ALL: Policy = Policy { color: true, translation: true, cutout: true };

    /// No augmentation.
    pub const NONE: Policy = Policy { color: false, translation: false, cutout: false };

    /// Parses comma-separated names (any order, spaces allowed) or `none`.
    pub fn parse(s: &str) -> Result<Policy> {
        let bad = |what: String| {
            Error::Invalid(format!(
                "augmentation policy {s:?}: {what}; use `none` or a comma-separated list of {}, e.g. \
                 `color,translation,cutout`",
                Policy::NAMES.join(", ")
            ))
        };
        let names: Vec<&str> = s.split(',').map(str::trim).collect();
        if names == ["none"] {
            return Ok(Policy::NONE);
        }
        let mut p = Policy::NONE;
        for name in names {
            let flag = match name {
                "color" => &mut p.color,
                "translation" => &mut p.translation,
                "cutout" => &mut p.cutout,
                "" => return Err(bad("an empty name".into())),
                "none" => return Err(bad("`none` cannot be combined with other names".into())),
                other => return Err(bad(format!("unknown name {other:?}"))),
            };
            if *flag {
                return Err(bad(format!("{name:?} is named twice")));
            }
            *flag = true;
        }
        Ok(p)
    }

    /// Whether nothing runs.
    pub fn is_none(&self) -> bool {
        *self == Policy::NONE
    }
}

impl FromStr for Policy {
    type Err = Error;
    fn from_str(s: &str) -> Result<Policy> {
        Policy::parse(s)
    }
}

impl From<Policy> for String {
    fn from(p: Policy) -> String {
        p.to_string()
    }
}

impl TryFrom<String> for Policy {
    type Error = crate::error::Error;
    fn try_from(s: String) -> Result<Policy> {
        Policy::parse(&s)
    }
}

impl fmt::Display for Policy {
    /// The canonical string (`color,translation,cutout` order, or `none`); parses back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let on = [self.color, self.translation, self.cutout];
        let names: Vec<&str> = Policy::NAMES.iter().zip(on).filter(|(_, on)| *on).map(|(n, _)| *n).collect();
        f.write_str(&if names.is_empty() { "none".to_string() } else { names.join(",") })
    }
}

/// The per-sample parameters of one augmentation of one batch (`None`: not applied).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Draw {
    /// Saturation factors `[N]` (colour, C > 1 only).
    pub saturation: Option<Vec<f32>>,
    /// Brightness offsets and contrast factors, `[N]` each (colour).
    pub brightness_contrast: Option<(Vec<f32>, Vec<f32>)>,
    /// `(dy, dx)` per sample (translation).
    pub shifts: Option<Vec<(i32, i32)>>,
    /// `(y0, x0, hh, ww)` per sample (cutout).
    pub boxes: Option<Vec<(i32, i32, usize, usize)>>,
}

/// `⌊v·ratio + ½⌋`, DiffAugment's `int(size * ratio + 0.5)`.
fn scaled(v: usize, ratio: f64) -> usize {
    (v as f64 * ratio + 0.5) as usize
}

/// Draws the parameters of `policy` for a batch of shape `[N, C, H, W]` from `rng`.
/// Colour parameters are drawn per sample in the order brightness, saturation,
/// contrast (saturation is drawn for one channel too, so the stream does not depend
/// on C), then all shifts, then all boxes.
pub fn draw(policy: &Policy, shape: &[usize], rng: &mut impl Rng) -> Result<Draw> {
    let &[n, c, h, w] = shape else {
        return Err(Error::Invalid(format!("augmentation needs images [N, C, H, W], got shape {shape:?}")));
    };
    let mut d = Draw::default();
    if policy.color {
        let (mut b, mut s, mut k) = (Vec::with_capacity(n), Vec::with_capacity(n), Vec::with_capacity(n));
        for _ in 0..n {
            b.push(rng.gen_range(-0.5f32..0.5));
            s.push(rng.gen_range(0.0f32..2.0));
            k.push(rng.gen_range(0.5f32..1.5));
        }
        d.saturation = (c > 1).then_some(s);
        d.brightness_contrast = Some((b, k));
    }
    if policy.translation {
        let (ry, rx) = (scaled(h, 0.125) as i32, scaled(w, 0.125) as i32);
        d.shifts = Some((0..n).map(|_| (rng.gen_range(-ry..=ry), rng.gen_range(-rx..=rx))).collect());
    }
    if policy.cutout {
        let (hh, ww) = (scaled(h, 0.5), scaled(w, 0.5));
        d.boxes = Some(
            (0..n)
                .map(|_| {
                    let cy = rng.gen_range(0..h + 1 - hh % 2) as i32;
                    let cx = rng.gen_range(0..w + 1 - ww % 2) as i32;
                    (cy - (hh / 2) as i32, cx - (ww / 2) as i32, hh, ww)
                })
                .collect(),
        );
    }
    Ok(d)
}

impl Draw {
    /// Applies the drawn augmentations to `x: [N, C, H, W]` on the tape: colour
    /// (saturation, then brightness + contrast), translation, cutout. Gradients flow
    /// back through every op; with nothing drawn, `x` itself is returned.
    pub fn apply(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let mut y = x;
        if let Some(s) = &self.saturation {
            y = tape.saturation(y, s)?;
        }
        if let Some((b, c)) = &self.brightness_contrast {
            y = tape.brightness_contrast(y, b, c)?;
        }
        if let Some(shifts) = &self.shifts {
            y = tape.translate(y, shifts)?;
        }
        if let Some(boxes) = &self.boxes {
            y = tape.cutout(y, boxes)?;
        }
        Ok(y)
    }
}

/// Draws fresh parameters for `x`'s batch from `rng` and applies them (DiffAugment
/// draws anew for every discriminator input, real and fake).
pub fn apply(tape: &mut Tape, x: Var, policy: &Policy, rng: &mut impl Rng) -> Result<Var> {
    if policy.is_none() {
        return Ok(x);
    }
    let shape = tape.value(x).shape().to_vec();
    draw(policy, &shape, rng)?.apply(tape, x)
}
