//! Whether a generator still translates or has collapsed to a template (a failure of GANs on
//! small or unfamiliar routes: every query mapped to one texture, or frames with little
//! structure — tunnels, night — mapped to one generic landscape). Two numbers over a set of
//! inputs x and their translations G(x), both `[N, C, H, W]` in [−1, 1]:
//!
//! - **spread**: the mean distance between the translations of different inputs over the mean
//!   distance between the inputs themselves (pairs of up to [`MAX_FRAMES`] frames spread over
//!   the set). A collapsed generator gives ≈ 0; one that keeps each input's content, ≈ 1.
//! - **structure**: the mean correlation of x's and G(x)'s patch-normalised grey values (8×8
//!   patches, SeqSLAM's normalisation): whether the translation keeps the layout of edges and
//!   shading that place recognition matches on. A template correlates with any input only as
//!   much as unrelated frames do.
//!
//! [`COLLAPSED_SPREAD`] marks a checkpoint as collapsed; validation never keeps one as the best.
//!
//! A frame with no structure of its own (black, a dark tunnel: its patches flat to within
//! [`FLAT_CONTRAST`] grey levels) has none to keep: its structure correlation measures sensor
//! noise, whatever the translation. What such a frame's translation should keep is its
//! flatness; [`Collapse::contrasts`] gives each frame's patch contrast, to tell a translation
//! that stays flat from one that paints a scene over the input.

use super::seqslam::patch_normalise;
use crate::data::Domain;
use crate::error::{Error, Result};
use rayon::prelude::*;

/// Frames the spread compares at most (evenly spread over the set): pairs grow as N².
pub const MAX_FRAMES: usize = 64;

/// Below this spread a generator is taken as collapsed.
pub const COLLAPSED_SPREAD: f64 = 0.25;

/// Below this mean patch contrast (grey levels, 0–255) a frame is flat: the training's
/// structure term damps such patches ([`crate::train::STRUCTURE_EPS`]: a standard deviation
/// of ~0.03 on the model's [−1, 1] scale, 4 grey levels).
pub const FLAT_CONTRAST: f64 = 4.0;

/// The two measures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Collapse {
    pub spread: f64,
    pub structure: f64,
}

/// The mean of `values` summed one after another in their order: parallel code collects its
/// per-item values and averages them here, so the bits do not depend on how rayon split the
/// work (a parallel sum's order does, and so would `val_spread` in `best.safetensors`).
pub fn ordered_mean(values: &[f64]) -> f64 {
    values.iter().fold(0.0, |sum, v| sum + v) / values.len() as f64
}

impl Collapse {
    /// Of `inputs` and their `translations` (the same shape).
    pub fn measure(inputs: &Domain, translations: &Domain) -> Result<Collapse> {
        Ok(Collapse::measure_each(inputs, translations)?.0)
    }

    /// [`Collapse::measure`] and each input's structure ([`Collapse::structures`]), which the
    /// measure's mean is made of.
    pub fn measure_each(inputs: &Domain, translations: &Domain) -> Result<(Collapse, Vec<f64>)> {
        // checks that the two sets match
        let structures = Collapse::structures(inputs, translations)?;
        if inputs.n < 2 {
            return Err(Error::Invalid(format!("collapse: {} input; the spread needs at least 2 frames", inputs.n)));
        }
        let pick: Vec<usize> = (0..inputs.n.min(MAX_FRAMES)).map(|i| i * inputs.n / inputs.n.min(MAX_FRAMES)).collect();
        let (x, g) = (inputs.select(&pick), translations.select(&pick));
        let mean_distance = |d: &Domain| {
            let len = d.data.len() / d.n;
            let row = |i: usize| &d.data[i * len..(i + 1) * len];
            let pairs: Vec<(usize, usize)> = (0..d.n).flat_map(|i| (i + 1..d.n).map(move |j| (i, j))).collect();
            let distances: Vec<f64> = pairs
                .par_iter()
                .map(|&(i, j)| row(i).iter().zip(row(j)).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt())
                .collect();
            ordered_mean(&distances)
        };
        let (dx, dg) = (mean_distance(&x), mean_distance(&g));
        // identical inputs: nothing to spread, and nothing collapsed
        let spread = if dx > 0.0 { dg / dx } else { 1.0 };
        let structure = structures.iter().sum::<f64>() / inputs.n as f64;
        Ok((Collapse { spread, structure }, structures))
    }

    /// Each input's structure kept: the correlation of its and its translation's
    /// patch-normalised grey values.
    pub fn structures(inputs: &Domain, translations: &Domain) -> Result<Vec<f64>> {
        if inputs.shape != translations.shape || inputs.n != translations.n {
            return Err(Error::Invalid(format!(
                "collapse: {} inputs of {:?} and {} translations of {:?}",
                inputs.n, inputs.shape, translations.n, translations.shape
            )));
        }
        let [_, h, w] = inputs.shape;
        let grey = |d: &Domain| patch_normalise(&d.grey_pixels(), h, w, 8);
        let (px, pg) = (grey(inputs), grey(translations));
        Ok(px
            .par_chunks(h * w)
            .zip(pg.par_chunks(h * w))
            .map(|(a, b)| {
                let dot: f64 = a.iter().zip(b).map(|(u, v)| (u * v) as f64).sum();
                let norm = |x: &[f32]| x.iter().map(|u| (u * u) as f64).sum::<f64>().sqrt();
                let (na, nb) = (norm(a), norm(b));
                if na > 0.0 && nb > 0.0 {
                    dot / (na * nb)
                } else {
                    0.0
                }
            })
            .collect())
    }

    /// Each frame's patch contrast: the mean over its 8×8 patches of the standard deviation of
    /// its grey values (0–255), `frames: [N, C, H, W]`.
    pub fn contrasts(frames: &Domain) -> Vec<f64> {
        let [_, h, w] = frames.shape;
        let grey = frames.grey_pixels();
        grey.par_chunks(h * w)
            .map(|img| {
                let (mut sum, mut patches) = (0.0, 0usize);
                for y0 in (0..h).step_by(8) {
                    for x0 in (0..w).step_by(8) {
                        let (y1, x1) = ((y0 + 8).min(h), (x0 + 8).min(w));
                        let cells = || (y0..y1).flat_map(move |y| (x0..x1).map(move |x| img[y * w + x] as f64));
                        let m = ((y1 - y0) * (x1 - x0)) as f64;
                        let mean = cells().sum::<f64>() / m;
                        sum += (cells().map(|v| (v - mean).powi(2)).sum::<f64>() / m).sqrt();
                        patches += 1;
                    }
                }
                sum / patches as f64
            })
            .collect()
    }

    /// Whether the spread is below [`COLLAPSED_SPREAD`].
    pub fn collapsed(&self) -> bool {
        self.spread < COLLAPSED_SPREAD
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize, seed: u32) -> Domain {
        let shape = [1, 16, 24];
        let len = 16 * 24;
        let data = (0..n * len)
            .map(|i| {
                let (f, p) = ((i / len) as u32, (i % len) as u32);
                (((p.wrapping_mul(2654435761) ^ f.wrapping_mul(40503) ^ seed) % 1000) as f32 / 500.0) - 1.0
            })
            .collect();
        Domain { data, n, shape }
    }

    #[test]
    fn the_identity_keeps_everything_and_a_template_keeps_nothing() {
        let x = frames(10, 1);
        let same = Collapse::measure(&x, &x).unwrap();
        assert!((same.spread - 1.0).abs() < 1e-9 && (same.structure - 1.0).abs() < 1e-6, "{same:?}");
        assert!(!same.collapsed());
        // every input to the same frame
        let one = frames(1, 9);
        let template = Domain { data: one.data.repeat(10), ..x.clone() };
        let c = Collapse::measure(&x, &template).unwrap();
        assert_eq!(c.spread, 0.0);
        assert!(c.collapsed() && c.structure.abs() < 0.2, "{c:?}");
        // a contrast change keeps the structure exactly and halves the spread
        let half = Domain { data: x.data.iter().map(|v| v * 0.5).collect(), ..x.clone() };
        let h = Collapse::measure(&x, &half).unwrap();
        assert!((h.spread - 0.5).abs() < 1e-9 && h.structure > 0.999, "{h:?}");
        assert!(Collapse::measure(&x, &frames(9, 1)).is_err());
    }

    /// A constant frame has contrast 0; two-level stripes of ±a (grey levels) within every
    /// 8×8 patch have contrast a, on partial patches at the edges too.
    #[test]
    fn contrast_is_the_mean_patch_deviation_in_grey_levels() {
        let flat = Domain { data: vec![0.3; 2 * 13 * 21], n: 2, shape: [1, 13, 21] };
        assert!(Collapse::contrasts(&flat).iter().all(|&c| c.abs() < 1e-9));
        // a = 10 grey levels: ±10/127.5 on the model's scale, alternating by column
        let a = 10.0 / 127.5;
        let data: Vec<f32> = (0..13 * 22).map(|i| if i % 2 == 0 { a } else { -a }).collect();
        let stripes = Domain { data, n: 1, shape: [1, 13, 22] };
        let c = Collapse::contrasts(&stripes)[0];
        assert!((c - 10.0).abs() < 1e-3, "contrast {c}, want 10");
    }
}
