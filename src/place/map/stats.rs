//! The standardisation statistics of a map's parts: the references' per-dimension mean and
//! 1/σ ([`Stats`]), and which statistics standardise a stream's frames ([`QueryStats`]).

use crate::error::{Error, Result};
use crate::place::Descriptors;
use rayon::prelude::*;

/// Per-dimension standardisation statistics of a set of descriptors, as f32: `mean` and
/// `scale` = 1/σ (the 1/N variance; 0 where σ = 0, so such a dimension becomes 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub scale: Vec<f32>,
}

impl Stats {
    /// The statistics of `d: [N, D]` over its N rows, in f64 as
    /// [`descriptor::standardise`](crate::place::descriptor::standardise) takes them (two
    /// passes), rounded to f32; deterministic.
    pub fn of(d: &Descriptors) -> Result<Stats> {
        let (n, dim) = (d.len(), d.dim);
        if n == 0 {
            return Err(Error::Invalid("standardisation statistics of no descriptors".into()));
        }
        // blocks of rows summed in parallel, then the blocks' sums added in order: the same
        // bits whatever the thread count
        let sum = |f: &(dyn Fn(usize, f32) -> f64 + Sync)| -> Vec<f64> {
            let blocks: Vec<Vec<f64>> = d
                .data
                .par_chunks(dim * 64)
                .map(|block| {
                    let mut s = vec![0.0f64; dim];
                    for row in block.chunks(dim) {
                        for (j, (a, &v)) in s.iter_mut().zip(row).enumerate() {
                            *a += f(j, v);
                        }
                    }
                    s
                })
                .collect();
            blocks.iter().fold(vec![0.0; dim], |a, b| a.iter().zip(b).map(|(x, y)| x + y).collect())
        };
        let mean: Vec<f64> = sum(&|_, v| v as f64).iter().map(|s| s / n as f64).collect();
        let sq = sum(&|j, v| (v as f64 - mean[j]).powi(2));
        Ok(Stats {
            mean: mean.iter().map(|&m| m as f32).collect(),
            scale: sq.iter().map(|&s| if s > 0.0 { (n as f64 / s).sqrt() as f32 } else { 0.0 }).collect(),
        })
    }

    /// `d` standardised with these statistics: `(v − mean)·scale` in f64, rounded to f32.
    pub fn apply(&self, d: &Descriptors) -> Result<Descriptors> {
        if d.dim != self.mean.len() {
            return Err(Error::Invalid(format!(
                "standardising descriptors of {} values with statistics of {}",
                d.dim,
                self.mean.len()
            )));
        }
        let mut data = d.data.clone();
        data.par_chunks_mut(d.dim).for_each(|row| {
            for ((v, &m), &k) in row.iter_mut().zip(&self.mean).zip(&self.scale) {
                *v = ((*v as f64 - m as f64) * k as f64) as f32;
            }
        });
        Descriptors::new(d.dim, data)
    }
}

/// Which statistics standardise a stream's frames (`loopgan match --query-stats`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum QueryStats {
    /// The references' (the map's): each frame's descriptor depends on that frame alone.
    Map,
    /// The stream's so far, causally: frame t with the mean and variance of frames 1..=t, the
    /// map's counting as 10 more frames (RUNNING_PRIOR); the closest a stream gets to `loopgan
    /// eval`'s standardisation of the queries over all the queries.
    Running,
}

/// How many frames the map's statistics count as at the start of a stream standardised with
/// [`QueryStats::Running`]: chosen on the validation frames of the measurement in [the map's
/// docs](super) (single-frame R@1 0.887 for 10, 0.845 for 50, 0.835 for 200).
pub const RUNNING_PRIOR: f64 = 10.0;
