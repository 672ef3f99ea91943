//! The stream [`Describer`]: a stream's frames, in order, as a map's matched descriptors,
//! standardised by the statistics [`QueryStats`] chooses; with the describing it shares with
//! [`Map::build`] and [`Map::describe`] (each part described, standardised, joined).

use super::stats::{QueryStats, RUNNING_PRIOR};
use super::{Map, Part};
use crate::data::Domain;
use crate::error::{Error, Result};
use crate::infer::{self, Direction};
use crate::nn::model::Gan;
use crate::place::gan::describe_source;
use crate::place::method::Recipe;
use crate::place::{descriptor, Descriptors};

/// Each part's raw descriptors of `frames` (`[N, C, H, W]` in [−1, 1] at the model's
/// shape). Queries (`queries`) are translated by `g_ba` first for the parts that say so (once
/// for all of them); references are always described as they are, as `loopgan eval` does.
pub(super) fn describe_parts(
    gan: &mut Gan,
    recipes: &[Recipe],
    frames: &Domain,
    queries: bool,
) -> Result<Vec<Descriptors>> {
    if frames.shape != gan.config.image_shape() {
        return Err(Error::Invalid(format!(
            "frames of {:?}, the model takes {:?}",
            frames.shape,
            gan.config.image_shape()
        )));
    }
    let translate = |r: &Recipe| queries && r.translated;
    let translated = if recipes.iter().any(translate) {
        Some(Domain { data: infer::translate_all(gan, Direction::BToA, frames)?, ..frames.clone() })
    } else {
        None
    };
    recipes
        .iter()
        .map(|r| {
            describe_source(
                gan,
                if translate(r) { translated.as_ref().expect("translated above") } else { frames },
                r.source,
            )
        })
        .collect()
}

/// The matched descriptor from each part's raw descriptors: standardised with the part's
/// statistics, then (several parts) each part's rows to unit length, concatenated; then every
/// row to unit length.
pub(super) fn combine(parts: &[Part], raw: Vec<Descriptors>) -> Result<Descriptors> {
    let standardised: Vec<Descriptors> = parts
        .iter()
        .zip(raw)
        .map(|(p, d)| match &p.stats {
            Some(s) => s.apply(&d),
            None => Ok(d),
        })
        .collect::<Result<_>>()?;
    join(standardised)
}

/// Standardised parts as one matched descriptor: (several parts) each part's rows to unit
/// length, concatenated; then every row to unit length.
fn join(parts: Vec<Descriptors>) -> Result<Descriptors> {
    let joined = match parts.as_slice() {
        [one] => one.clone(),
        many => descriptor::fuse(&many.iter().collect::<Vec<_>>())?,
    };
    Ok(descriptor::unit_rows(&joined))
}

/// One part's running statistics (Welford's, in f64).
#[derive(Clone, Debug)]
struct Running {
    mean: Vec<f64>,
    m2: Vec<f64>,
    count: f64,
}

/// Describes a stream's frames, in order, for one map ([`QueryStats`]).
pub struct Describer<'m> {
    map: &'m Map,
    running: Option<Vec<Option<Running>>>,
}

impl<'m> Describer<'m> {
    /// A describer of frames for `map`, standardised by `stats`.
    pub fn new(map: &'m Map, stats: QueryStats) -> Self {
        let running = (stats == QueryStats::Running).then(|| {
            map.parts
                .iter()
                .map(|p| {
                    p.stats.as_ref().map(|s| Running {
                        mean: s.mean.iter().map(|&m| m as f64).collect(),
                        m2: s
                            .scale
                            .iter()
                            .map(|&k| if k > 0.0 { RUNNING_PRIOR / (k as f64 * k as f64) } else { 0.0 })
                            .collect(),
                        count: RUNNING_PRIOR,
                    })
                })
                .collect()
        });
        Describer { map, running }
    }

    /// The matched descriptors of the stream's next `frames` (in order), `[n, D]`, unit rows:
    /// as [`Map::describe`], the standardised parts by the chosen statistics; with
    /// [`QueryStats::Running`], frame t's from the frames up to t alone.
    pub fn describe(&mut self, gan: &mut Gan, frames: &Domain) -> Result<Descriptors> {
        let Some(running) = self.running.as_mut() else {
            return self.map.describe(gan, frames);
        };
        let raw = self.map.describe_raw(gan, frames)?;
        let mut parts = Vec::with_capacity(raw.len());
        for ((part, mut d), run) in self.map.parts.iter().zip(raw).zip(running.iter_mut()) {
            if let Some(r) = run {
                if d.dim != part.dim {
                    return Err(Error::Invalid(format!("a part of {} values, the map's has {}", d.dim, part.dim)));
                }
                for row in d.data.chunks_mut(part.dim) {
                    r.count += 1.0;
                    for ((v, m), m2) in row.iter_mut().zip(r.mean.iter_mut()).zip(r.m2.iter_mut()) {
                        let x = *v as f64;
                        let delta = x - *m;
                        *m += delta / r.count;
                        *m2 += delta * (x - *m);
                        let var = *m2 / r.count;
                        *v = if var > 0.0 { ((x - *m) / var.sqrt()) as f32 } else { 0.0 };
                    }
                }
            }
            parts.push(d);
        }
        join(parts)
    }
}
