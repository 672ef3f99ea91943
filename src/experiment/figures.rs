//! `translations.png`: what the generator does to the test queries — one row per
//! frame: the winter query, its summer translation by `g_ba`, the true summer reference
//! (a VPR dataset's: the first correct reference, mid-grey for a query with none), each pixel
//! drawn as a block so that small frames are big enough to see.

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
    let (q, r) = match &e.unaligned {
        None => {
            let pair = crate::place::baseline::load_pair(&e.train.b, &e.train.a, frames, e.train.skip_bad)?;
            let pick = spread(&pair.kept);
            let load = |dir: &std::path::Path| {
                crate::data::domain::load_at(dir, gan.config.image_shape(), frames, e.train.skip_bad, &pick)
            };
            (load(&e.train.b)?, load(&e.train.a)?)
        }
        Some(u) => {
            let all = Some(crate::data::FrameRange { first: 1, last: u.references });
            let (q, r, truth) = crate::place::gan::load_unaligned(
                &e.train.b,
                &e.train.a,
                &gan.config,
                (frames, all),
                &u.truth,
                e.train.skip_bad,
            )?;
            let pick = spread(&(0..q.n).collect::<Vec<_>>());
            // each query's first correct reference, mid-grey where it has none
            let size = q.data.len() / q.n.max(1);
            let rd: Vec<f32> = pick
                .iter()
                .flat_map(|&i| match truth.references_of(i).first() {
                    Some(&j) => r.select(&[j]).data,
                    None => vec![0.0; size],
                })
                .collect();
            let picked = q.select(&pick);
            let references = crate::data::Domain { data: rd, ..picked.clone() };
            (picked, references)
        }
    };
    let t = infer::translate_all(&mut gan, Direction::BToA, &q)?;
    let [c, h, w] = gan.config.image_shape();
    let cols = [image_io::from_unit(&q.data), image_io::from_unit(&t), image_io::from_unit(&r.data)];
    let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
    let grid = image_io::grid(&refs, q.n, c, h, w);
    let path = e.train.out.join("translations.png");
    let scale = MIN_WIDTH.div_ceil(w).max(1) as u32;
    image_io::save_png_scaled(&path, &grid, c, q.n * h, cols.len() * w, scale)?;
    Ok(path)
}

/// [`ROWS`] of `kept`, spread evenly.
fn spread(kept: &[usize]) -> Vec<usize> {
    let (n, rows) = (kept.len(), ROWS.min(kept.len()));
    (0..rows).map(|i| kept[i * n / rows.max(1)]).collect()
}
