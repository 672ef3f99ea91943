//! `translations.png`: what the generator does to the test queries — one row per
//! frame: the winter query, its summer translation by `g_ba`, the true summer reference,
//! each pixel drawn as a block so that small frames are big enough to see.

use super::Experiment;
use crate::data::image_io;
use crate::error::Result;
use crate::infer::{self, Direction};
use std::path::PathBuf;

/// Rows in the grid, spread evenly over the test frames.
const ROWS: usize = 8;
/// Frames are drawn at least this wide (nearest-neighbour upscaling by a whole factor).
const MIN_WIDTH: usize = 256;

/// Writes `translations.png` into the run folder and returns its path.
pub fn translation_grid(e: &Experiment) -> Result<PathBuf> {
    let mut gan = crate::nn::model::Gan::load(&e.checkpoint(), e.train.backend)?.0;
    let frames = Some(e.split.test);
    let pair = crate::place::baseline::load_pair(&e.train.b, &e.train.a, frames, e.train.skip_bad)?;
    let n = pair.kept.len();
    let pick: Vec<usize> = (0..ROWS.min(n)).map(|i| pair.kept[i * n / ROWS.min(n).max(1)]).collect();
    let load = |dir: &std::path::Path| {
        crate::data::domain::load_at(dir, gan.config.image_shape(), frames, e.train.skip_bad, &pick)
    };
    let (q, r) = (load(&e.train.b)?, load(&e.train.a)?);
    let t = infer::translate_all(&mut gan, Direction::BToA, &q)?;
    let [c, h, w] = gan.config.image_shape();
    let cols = [image_io::from_unit(&q.data), image_io::from_unit(&t), image_io::from_unit(&r.data)];
    let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
    let grid = image_io::grid(&refs, pick.len(), c, h, w);
    let path = e.train.out.join("translations.png");
    let scale = MIN_WIDTH.div_ceil(w).max(1) as u32;
    image_io::save_png_scaled(&path, &grid, c, pick.len() * h, cols.len() * w, scale)?;
    Ok(path)
}
