//! `translations.png`: what the generator does to the test queries — one row per
//! frame: the winter query, its summer translation by `g_ba`, the true summer reference
//! (a VPR dataset's: the first correct reference, mid-grey for a query with none), each pixel
//! drawn as a block so that small frames are big enough to see.

use super::Experiment;
use crate::data::image_io;
use crate::data::Domain;
use crate::error::Result;
use crate::place::gan::Loaded;
use std::path::PathBuf;

/// Rows in the grid, spread evenly over the test frames.
const ROWS: usize = 8;
/// Frames are drawn at least this wide (nearest-neighbour upscaling by a whole factor).
const MIN_WIDTH: usize = 256;

/// Writes `translations.png` into the run folder from what the evaluation loaded and
/// translated (`loaded`: the test queries, the references and the queries' translations at the
/// model's size) and returns its path.
pub fn translation_grid(e: &Experiment, loaded: &Loaded) -> Result<PathBuf> {
    let (queries, translated, references) = (&loaded.queries, &loaded.translated, &loaded.references);
    let pick = spread(&(0..queries.n).collect::<Vec<_>>());
    let r = match &loaded.truth {
        // frame-aligned: query i's place is reference i
        None => references.select(&pick),
        Some(truth) => {
            // each query's first correct reference, mid-grey where it has none
            let size = queries.data.len() / queries.n.max(1);
            let rd: Vec<f32> = pick
                .iter()
                .flat_map(|&i| match truth.references_of(i).first() {
                    Some(&j) => references.select(&[j]).data,
                    None => vec![0.0; size],
                })
                .collect();
            Domain { data: rd, ..queries.select(&pick) }
        }
    };
    let (q, t) = (queries.select(&pick), translated.select(&pick));
    let [c, h, w] = loaded.gan.config.image_shape();
    let cols = [image_io::from_unit(&q.data), image_io::from_unit(&t.data), image_io::from_unit(&r.data)];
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
