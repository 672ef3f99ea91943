//! `translations.png`: what the generator does to the test queries — one row per
//! frame: the winter query, its summer translation by `g_ba`, the true summer reference.

use super::Experiment;
use crate::data::image_io;
use crate::error::Result;
use crate::infer::{self, Direction};
use crate::train::session;
use std::path::PathBuf;

/// Rows in the grid, spread evenly over the test frames.
const ROWS: usize = 8;

/// Writes `translations.png` into the run folder and returns its path.
pub fn translation_grid(e: &Experiment) -> Result<PathBuf> {
    let mut gan = session::load_model(&e.checkpoint(), e.train.backend)?;
    let frames = Some(e.split.test);
    let (q, _, _) = session::load_for_model(&e.train.b, &gan.config, frames, e.train.skip_bad)?;
    let (r, _, _) = session::load_for_model(&e.train.a, &gan.config, frames, e.train.skip_bad)?;
    let n = q.n.min(r.n);
    let pick: Vec<usize> = (0..ROWS.min(n)).map(|i| i * n / ROWS.min(n).max(1)).collect();
    let (q, r) = (q.select(&pick), r.select(&pick));
    let t = infer::translate_all(&mut gan, Direction::BToA, &q)?;
    let [c, h, w] = gan.config.image_shape();
    let cols = [image_io::from_unit(&q.data), image_io::from_unit(&t), image_io::from_unit(&r.data)];
    let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
    let grid = image_io::grid(&refs, pick.len(), c, h, w);
    let path = e.train.out.join("translations.png");
    image_io::save_png(&path, &grid, c, pick.len() * h, cols.len() * w)?;
    Ok(path)
}
