//! A map for place recognition on a route of one's own (`loopgan index`, `loopgan match`):
//! one reference traverse described once by one method of
//! [`super::gan`], saved as one safetensors file, so that a stream of new frames can be
//! matched against it frame by frame ([`super::online`]) without describing the references
//! again.
//!
//! What a map holds:
//!
//! - `references` `[N, D]`: the reference frames' descriptors as they are matched, each row
//!   scaled to unit length (the cosine of two rows is their dot product). A descriptor of
//!   several parts (`fused-std`) has each part's rows scaled to unit length before they are
//!   concatenated, as [`super::descriptor::fuse`] does, so its cosine is the mean of the
//!   parts' cosines.
//! - `stats.K.mean`, `stats.K.scale` `[D_K]` for each standardised part K: the per-dimension
//!   mean and 1/σ (the 1/N variance; 0 for a dimension that is constant) over the
//!   references, which standardised them. `loopgan eval` standardises the queries over the
//!   queries; a stream cannot see its future frames, so by default
//!   ([`QueryStats::Running`]) frame t is standardised with the statistics of frames 1..=t,
//!   these counting as a prior, and with `--query-stats map` with these alone.
//! - optionally `projection` `[K, D]` and `projected` `[N, K]` (`--dims K`): the K leading
//!   principal directions of the references' descriptors ([`super::pca`]) and the references
//!   in them, which [`super::online`] scans instead of the D-wide rows (a 28 000-frame map of
//!   `fused-std` at 64×32 and base 32 is 28 000 × 4096 values, 459 MB: more than one pass
//!   over it fits in the 5 ms a frame the robot has).
//! - metadata: `format` (`loopgan-map`), `version`, `method`, the checkpoint it was built with
//!   (`checkpoint`: its path then, `checkpoint_crc32`: the CRC-32 of the file's bytes,
//!   `checkpoint_bytes`, `checkpoint_step`), `names` (the reference files, a JSON list, row i
//!   is `names[i]`), `reference_dir`, `parts` (each part's source and width, JSON), `dims` and
//!   the model's `config` (size, channels, widths), as checkpoints store it.
//!
//! The file's checksum covers its metadata as well as its tensors
//! ([`checkpoint::CHECKSUM_KEY`]). [`Map::load`] refuses a file without one, a map of an earlier
//! version (whose checksum left the metadata out: rebuild it), and content that a recomputed
//! checksum would hide ([`Map::validate`]); [`Map::build`] refuses references a map could not
//! tell apart (fewer than [`MIN_REFERENCES`], frames that are all one picture, descriptors of
//! zeros).
//!
//! **Measured** on the Nordland sample (`data/nordland_sample`) with a base-32, F-512
//! checkpoint trained on summer 421:810 and winter 811:1200 and chosen on validation frames
//! 301:420 (step 500): the map of the summer frames, the winter frames as the stream, on the
//! frames `loopgan eval` keeps after its motion filter, R@1 within ±1 frame, `fused-std`:
//!
//! | frames | eval n = 1 (queries over queries) | map stats, n = 1 | running, n = 1 | map stats, `--seq 10` | running, `--seq 10` |
//! |---|---|---|---|---|---|
//! | validation 301:420 (97) | 0.866 | 0.773 | **0.887** | 0.979 | 0.979 |
//! | test 1:300 (202) | 0.584 | 0.426 | **0.550** | 0.936 | **0.941** |
//!
//! (`eval` at n = 10 on the test: 0.911 for the concatenated sequences, 0.921 for
//! `seqslam-fused-std`'s trajectories centred on the query, which see 5 future frames.)
//! Standardising the stream with the map's statistics costs R@1 at single frames (a winter
//! frame's descriptor keeps winter's mean), the causal running statistics
//! ([`QueryStats::Running`]) win most of it back, and the sequence search makes up the rest.
//! On frames 1:1200 (977 kept), 256 principal directions re-ranked on 64 candidates gave the
//! whole descriptors' single-frame R@1 (0.512; 0.455 without re-ranking) and 0.966 against
//! 0.968 at `--seq 10`.

mod checks;

pub use checks::{MIN_REFERENCES, ORTHONORMAL_TOLERANCE, PROJECTED_TOLERANCE, UNIT_TOLERANCE};

use super::descriptor::Pool;
use super::method::{self, Matcher, Recipe, Source};
use super::{descriptor, pca, Descriptors};
use crate::data::Domain;
use crate::error::{Error, Result};
use crate::infer::{self, Direction};
use crate::nn::checkpoint;
use crate::nn::model::{Gan, ModelConfig};
use rayon::prelude::*;
use std::path::Path;

/// The metadata `format` of a map file.
pub const FORMAT: &str = "loopgan-map";
/// The metadata `version` this code writes and reads.
pub const VERSION: &str = "1";

/// The method `loopgan index` uses without `--method`: `fused-std`, the best descriptor on
/// validation frames by the README's criterion (§ Descriptors: mean R@1 over n = 1, 5, 10, 20
/// of 0.830 against 0.699 for `gan-conv-std`, the best GAN-only one), and the best at n = 1 on
/// the dev test (§ Results: 0.630 against 0.557).
pub const DEFAULT_METHOD: &str = method::FUSED_STD;

/// The methods a map can hold: those of [`method::REGISTRY`] whose matcher is the cosine of
/// single-frame descriptors (sequences come from `loopgan match --seq`). SeqSLAM proper and
/// the `seqslam-*-std` methods are left out: the latter's descriptors are `gan-conv-std`'s and
/// `fused-std`'s, and `match --seq` is their trajectory search.
pub fn methods() -> Vec<&'static str> {
    method::REGISTRY.iter().filter(|m| m.matcher == Matcher::Cosine).map(|m| m.name).collect()
}

/// The parts of method `name`'s descriptor, or an error naming the methods a map can hold.
pub fn parts_of(name: &str) -> Result<Vec<Recipe>> {
    let bad = |why: String| Error::Invalid(format!("{why}; a map holds one of {}", methods().join(", ")));
    match method::find(name).map(|m| (m.parts, m.matcher)) {
        Some((parts, Matcher::Cosine)) => Ok(parts.to_vec()),
        Some((_, Matcher::Sequence { .. })) => Err(bad(format!(
            "method {name:?} is a trajectory search over single-frame distances: index its descriptor (`{}`) and \
             match with `loopgan match --seq N`",
            name.trim_start_matches("seqslam-")
        ))),
        Some((_, Matcher::SeqSlam)) => {
            Err(bad(format!("method {name:?} is SeqSLAM on whole frames, not a descriptor to index")))
        }
        None => Err(bad(format!("unknown method {name:?}"))),
    }
}

/// How a part is named in the map's `parts` metadata.
fn source_name(s: Source) -> String {
    match s {
        Source::Pixels => "pixels".into(),
        Source::Patchnorm => "patchnorm".into(),
        Source::Fc1 => "d_a.fc1".into(),
        Source::Conv { layer, pool } => format!("d_a.enc{layer} ({pool})"),
        Source::Place => "d_a.place".into(),
    }
}

/// Per-dimension standardisation statistics of a set of descriptors, as f32: `mean` and
/// `scale` = 1/σ (the 1/N variance; 0 where σ = 0, so such a dimension becomes 0).
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub scale: Vec<f32>,
}

impl Stats {
    /// The statistics of `d: [N, D]` over its N rows, in f64 as
    /// [`descriptor::standardise`] takes them (two passes), rounded to f32; deterministic.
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

/// One part of a map's descriptor: how it is made, its width and, when standardised, the
/// references' statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    pub recipe: Recipe,
    pub dim: usize,
    pub stats: Option<Stats>,
}

/// The references in `K` principal directions of their descriptors (`--dims K`).
#[derive(Clone, Debug, PartialEq)]
pub struct Projection {
    /// `[K, D]`, orthonormal rows, leading direction first.
    pub basis: Descriptors,
    /// `[N, K]`: `references · basisᵀ`.
    pub references: Descriptors,
}

/// Which checkpoint a map was built with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CheckpointId {
    /// The path as it was given.
    pub path: String,
    /// CRC-32 of the file's bytes, 8 hex digits.
    pub crc32: String,
    /// The file's length.
    pub bytes: u64,
    /// Its `step` metadata.
    pub step: u64,
}

impl CheckpointId {
    /// The identity of the checkpoint file at `path` (read whole), its step from `step`.
    pub fn of(path: &Path, step: u64) -> Result<CheckpointId> {
        let bytes = std::fs::read(path)
            .map_err(|e| Error::File { path: path.display().to_string(), msg: format!("cannot read: {e}") })?;
        Ok(CheckpointId {
            path: path.display().to_string(),
            crc32: format!("{:08x}", crc32fast::hash(&bytes)),
            bytes: bytes.len() as u64,
            step,
        })
    }

    /// The identity of a loaded checkpoint, from the bytes its model was read from (a file
    /// replaced after the load, as a running `train` replaces its checkpoints, cannot lend
    /// its identity to the model loaded before).
    pub fn of_loaded(ck: &crate::nn::checkpoint::Checkpoint) -> CheckpointId {
        CheckpointId {
            path: ck.path.display().to_string(),
            crc32: format!("{:08x}", ck.file_crc32),
            bytes: ck.file_len,
            step: ck.step,
        }
    }
}

/// A map: one reference traverse described by one method (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub method: String,
    pub checkpoint: CheckpointId,
    pub config: ModelConfig,
    /// The reference files, row i of [`Map::references`] is `names[i]`.
    pub names: Vec<String>,
    /// The folder they came from (as given to `loopgan index`).
    pub reference_dir: String,
    pub parts: Vec<Part>,
    /// `[N, D]`, unit rows (a map holds no zero row: [`Map::validate`]).
    pub references: Descriptors,
    pub projection: Option<Projection>,
}

/// The descriptors of `source` for `frames`, as [`super::gan::describe_pair`] makes them before
/// standardisation.
pub use super::gan::describe_source;

/// The width of `source`'s descriptors for a model of `config` (enc_l of a base-w model on
/// H×W frames is `[w·2^(l−1), H/2^l, W/2^l]`).
pub fn source_width(source: Source, config: &ModelConfig) -> usize {
    let [_, h, w] = config.image_shape();
    match source {
        Source::Pixels | Source::Patchnorm => h * w,
        Source::Fc1 => config.feature_dim,
        Source::Conv { layer, pool } => {
            let c = config.base_channels << (layer - 1);
            match pool {
                Pool::Flatten => c * (h >> layer) * (w >> layer),
                Pool::Avg { rows, cols } | Pool::Max { rows, cols } => c * rows * cols,
            }
        }
        Source::Place => config.place_dim,
    }
}

/// The width of the matched descriptor of `parts` for a model of `config`.
pub fn descriptor_width(parts: &[Recipe], config: &ModelConfig) -> usize {
    parts.iter().map(|p| source_width(p.source, config)).sum()
}

/// Each part's raw descriptors of `frames` (`[N, C, H, W]` in [−1, 1] at the model's
/// shape). Queries (`queries`) are translated by `g_ba` first for the parts that say so (once
/// for all of them); references are always described as they are, as `loopgan eval` does.
fn describe_parts(gan: &mut Gan, recipes: &[Recipe], frames: &Domain, queries: bool) -> Result<Vec<Descriptors>> {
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
fn combine(parts: &[Part], raw: Vec<Descriptors>) -> Result<Descriptors> {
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
/// [`QueryStats::Running`]: chosen on the validation frames of the module docs' measurement
/// (single-frame R@1 0.887 for 10, 0.845 for 50, 0.835 for 200).
pub const RUNNING_PRIOR: f64 = 10.0;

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

/// `--dims auto`: the principal directions a map of `n` references of `dim` values is
/// scanned in — 256 when its rows would take more than [`AUTO_DIMS_BYTES`] (a pass over
/// them then costs more than the few ms a frame has), 128 when even 256 in bfloat16 would
/// take more than [`LARGE_SCAN_BYTES`] (above 524 288 references), else none (the whole rows).
pub fn auto_dims(n: usize, dim: usize) -> Option<usize> {
    if n.saturating_mul(dim).saturating_mul(4) <= AUTO_DIMS_BYTES || dim <= AUTO_DIMS {
        return None;
    }
    let large = n.saturating_mul(AUTO_DIMS * 2) > LARGE_SCAN_BYTES && dim > AUTO_DIMS_LARGE;
    let k = if large { AUTO_DIMS_LARGE } else { AUTO_DIMS };
    // as many directions as references would scan no fewer values than the rows
    (k <= checks::most_dims(n, dim)).then_some(k)
}

/// The bfloat16 scan above which `--dims auto` keeps [`AUTO_DIMS_LARGE`] directions: 256 MiB,
/// about 10 ms of memory traffic a frame on two cores (benches/README.md: 1 000 000 × 256 in 21 ms).
pub const LARGE_SCAN_BYTES: usize = 256 << 20;
/// The directions of a map past [`LARGE_SCAN_BYTES`]: on the demo's checkpoint, a map of summer
/// frames 1201–2400 of the trimmed Nordland route and their winter frames as the stream, 128
/// directions give the same R@1 single (re-ranked: 0.462) as 256 and 0.918 against 0.923 with
/// `--seq 10` (none: 0.927; 64: 0.906); measured on a map far smaller than those it applies to,
/// as no real map of that size exists here.
pub const AUTO_DIMS_LARGE: usize = 128;

/// The size of a map's rows above which `--dims auto` projects them: 64 MiB.
pub const AUTO_DIMS_BYTES: usize = 64 << 20;
/// The principal directions `--dims auto` keeps (module docs: as good as the whole
/// descriptors on Nordland with re-ranking; `benches/match.rs`: 28 000 references × 256 in
/// bfloat16 are scanned in 0.45–0.6 ms on two cores of an AMD EPYC).
pub const AUTO_DIMS: usize = 256;

impl Map {
    /// Describes `references` (`[N, C, H, W]` in [−1, 1] at the model's shape; file `names`)
    /// by `method` with `gan`: the raw parts, the references' statistics of the standardised
    /// ones, the matched descriptors, and with `dims` the leading `dims` principal directions.
    pub fn build(
        gan: &mut Gan,
        checkpoint: CheckpointId,
        method: &str,
        references: &Domain,
        names: Vec<String>,
        reference_dir: &str,
        dims: Option<usize>,
    ) -> Result<Map> {
        let recipes = parts_of(method)?;
        if names.len() != references.n {
            return Err(Error::Invalid(format!("{} reference frames for {} names", references.n, names.len())));
        }
        if references.n < MIN_REFERENCES {
            return Err(Error::Invalid(format!(
                "{} reference frame{} to index: a map needs at least {MIN_REFERENCES} (a match's confidence compares its \
                 best reference with another); give a folder (or --frames range) of more frames, or repair the frames \
                 --skip-bad skipped",
                references.n,
                if references.n == 1 { "" } else { "s" }
            )));
        }
        // before any describing: the descriptor's width comes from the model's sizes
        if let Some(k) = dims {
            let width = descriptor_width(&recipes, &gan.config);
            let most = checks::most_dims(references.n, width);
            if k == 0 || k > most {
                let give =
                    if most == 0 { "--dims none".to_string() } else { format!("--dims {most} at most (or none)") };
                return Err(Error::Invalid(format!(
                    "--dims {k}: {} references of the {method} descriptor ({width} values) can be scanned in fewer \
                     principal directions than there are references and values, 1 to {most}; give {give}",
                    references.n,
                )));
            }
        }
        let per = references.data.len() / references.n;
        let first = &references.data[..per];
        if references.data.chunks(per).all(|f| f == first) {
            return Err(Error::Invalid(format!(
                "all {} reference frames are the same picture: they do not differ, and a map of them could not tell \
                 one place from another; index the frames of a route",
                references.n
            )));
        }
        let raw = describe_parts(gan, &recipes, references, false)?;
        for (r, d) in recipes.iter().zip(&raw) {
            if d.dim != source_width(r.source, &gan.config) {
                return Err(Error::Invalid(format!(
                    "{method}: a part of {} values where the model's sizes give {}",
                    d.dim,
                    source_width(r.source, &gan.config)
                )));
            }
        }
        let parts: Vec<Part> = recipes
            .iter()
            .zip(&raw)
            .map(|(&recipe, d)| {
                Ok(Part { recipe, dim: d.dim, stats: if recipe.standardise { Some(Stats::of(d)?) } else { None } })
            })
            .collect::<Result<_>>()?;
        let refs = combine(&parts, raw)?;
        refuse_degenerate(&refs, &names, method)?;
        let projection = match dims {
            None => None,
            Some(k) => {
                let basis = pca::principal_directions(&refs, k, 1)?;
                let projected = pca::project(&refs, &basis)?;
                let pr = Projection { basis, references: projected };
                if let Err(why) = checks::projection(&refs, &pr) {
                    // the surplus directions of references that span fewer than k are 0
                    let spanned = (0..k).filter(|&j| checks::row_length(pr.basis.row(j)) > 0.5).count();
                    return Err(Error::Invalid(format!(
                        "--dims {k}: the references span only about {spanned} directions ({why}); give --dims {} or \
                         fewer, or --dims none",
                        spanned.max(1)
                    )));
                }
                Some(pr)
            }
        };
        let map = Map {
            method: method.to_string(),
            checkpoint,
            config: gan.config,
            names,
            reference_dir: reference_dir.to_string(),
            parts,
            references: refs,
            projection,
        };
        map.validate()?;
        Ok(map)
    }

    /// Refuses a map that [`Map::load`] would refuse: fewer than [`MIN_REFERENCES`], a name
    /// twice, a row not of unit length (± [`UNIT_TOLERANCE`]; a row of zeros among them), all
    /// rows the same descriptor, a negative or non-finite scale, or a projection that keeps as
    /// many directions as there are references or values, is not orthonormal (±
    /// [`ORTHONORMAL_TOLERANCE`]) or does not give the `projected` rows (±
    /// [`PROJECTED_TOLERANCE`]).
    pub fn validate(&self) -> Result<()> {
        let check = || -> std::result::Result<(), String> {
            checks::references(&self.names, &self.references)?;
            checks::stats(&self.parts)?;
            if let Some(pr) = &self.projection {
                checks::projection(&self.references, pr)?;
            }
            Ok(())
        };
        check().map_err(Error::Invalid)
    }

    /// The number of references.
    pub fn len(&self) -> usize {
        self.references.len()
    }

    /// Whether the map has no references (never, for a map that loaded).
    pub fn is_empty(&self) -> bool {
        self.references.is_empty()
    }

    /// The matched descriptors of query `frames` (`[n, C, H, W]` in [−1, 1] at the model's
    /// shape; one frame of a stream, or a few): described as the references were (translated
    /// first where the method says), standardised with the references' statistics, `[n, D]`
    /// with unit rows. Each frame's descriptor depends on that frame alone.
    pub fn describe(&self, gan: &mut Gan, frames: &Domain) -> Result<Descriptors> {
        combine(&self.parts, self.describe_raw(gan, frames)?)
    }

    /// Each part's descriptors of query `frames` before standardisation.
    pub fn describe_raw(&self, gan: &mut Gan, frames: &Domain) -> Result<Vec<Descriptors>> {
        let recipes: Vec<Recipe> = self.parts.iter().map(|p| p.recipe).collect();
        describe_parts(gan, &recipes, frames, true)
    }

    /// Refuses a checkpoint other than the one the map was built with.
    pub fn check_checkpoint(&self, map_path: &Path, ck: &CheckpointId) -> Result<()> {
        if ck.crc32 == self.checkpoint.crc32 && ck.bytes == self.checkpoint.bytes {
            return Ok(());
        }
        Err(Error::File {
            path: map_path.display().to_string(),
            msg: format!(
                "this map was built with checkpoint {} (step {}, CRC-32 {}, {} bytes), but --checkpoint {} is another \
                 (step {}, CRC-32 {}, {} bytes): its descriptors would not match the map's. Pass the map's checkpoint, \
                 or build a map for this one with `loopgan index --checkpoint {} --reference {} --method {}`",
                self.checkpoint.path,
                self.checkpoint.step,
                self.checkpoint.crc32,
                self.checkpoint.bytes,
                ck.path,
                ck.step,
                ck.crc32,
                ck.bytes,
                ck.path,
                self.reference_dir,
                self.method
            ),
        })
    }

    /// Writes the map to `path` (atomically, as checkpoints are).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut tensors =
            vec![("references".to_string(), vec![self.len(), self.references.dim], self.references.data.clone())];
        for (k, p) in self.parts.iter().enumerate() {
            if let Some(s) = &p.stats {
                tensors.push((format!("stats.{k}.mean"), vec![p.dim], s.mean.clone()));
                tensors.push((format!("stats.{k}.scale"), vec![p.dim], s.scale.clone()));
            }
        }
        if let Some(pr) = &self.projection {
            tensors.push(("projection".into(), vec![pr.basis.len(), pr.basis.dim], pr.basis.data.clone()));
            tensors.push((
                "projected".into(),
                vec![pr.references.len(), pr.references.dim],
                pr.references.data.clone(),
            ));
        }
        let parts: Vec<serde_json::Value> = self
            .parts
            .iter()
            .map(|p| {
                serde_json::json!({
                    "source": source_name(p.recipe.source),
                    "translated": p.recipe.translated,
                    "standardised": p.recipe.standardise,
                    "dim": p.dim,
                })
            })
            .collect();
        let c = &self.checkpoint;
        let meta: Vec<(String, String)> = [
            ("format", FORMAT.to_string()),
            ("version", VERSION.to_string()),
            ("method", self.method.clone()),
            ("checkpoint", c.path.clone()),
            ("checkpoint_crc32", c.crc32.clone()),
            ("checkpoint_bytes", c.bytes.to_string()),
            ("checkpoint_step", c.step.to_string()),
            ("names", serde_json::to_string(&self.names).expect("strings serialise")),
            ("reference_dir", self.reference_dir.clone()),
            ("parts", serde_json::Value::from(parts).to_string()),
            ("dims", self.projection.as_ref().map_or("none".to_string(), |p| p.basis.len().to_string())),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let config = serde_json::to_value(self.config).expect("a model config serialises");
        checkpoint::save(path, &tensors, &config, 0, &meta)
    }

    /// Reads a map [`Map::save`] wrote. Anything else — a checkpoint, a features file, a
    /// truncated or corrupted file, a map of another version — is an error naming the file.
    pub fn load(path: &Path) -> Result<Map> {
        let bad = |msg: String| Error::File { path: path.display().to_string(), msg };
        if !path.is_file() {
            return Err(bad("no such map file; build one with `loopgan index`".into()));
        }
        let ck = checkpoint::load(path)?;
        let meta = |key: &str| -> Result<&String> {
            ck.metadata
                .get(key)
                .ok_or_else(|| bad(format!("metadata `{key}` is missing; rebuild the map with `loopgan index`")))
        };
        match ck.metadata.get("format") {
            Some(f) if f == FORMAT => {}
            other => {
                let what = if ck.tensors.keys().any(|k| k.starts_with("g_ba.")) {
                    " (it holds a model: is it the checkpoint? pass that as --checkpoint)".to_string()
                } else if ck.tensors.contains_key("features") {
                    " (it is a `loopgan features` file)".to_string()
                } else {
                    String::new()
                };
                return Err(bad(format!(
                    "not a map written by `loopgan index` (metadata `format` is {other:?}, expected {FORMAT:?}){what}"
                )));
            }
        }
        if ck.checksum != checkpoint::Checksum::Full {
            return Err(bad(format!(
                "written by an earlier loopgan, whose checksum left the metadata (the names of the references among \
                 them) unchecked; rebuild it with `loopgan index --checkpoint {} --reference {} --method {}`",
                ck.metadata.get("checkpoint").map_or("CHECKPOINT", String::as_str),
                ck.metadata.get("reference_dir").map_or("FOLDER", String::as_str),
                ck.metadata.get("method").map_or(DEFAULT_METHOD, String::as_str),
            )));
        }
        let version = meta("version")?;
        if version != VERSION {
            return Err(bad(format!("a map of version {version}; this loopgan reads version {VERSION}: rebuild it")));
        }
        let method = meta("method")?.clone();
        let recipes = parts_of(&method).map_err(|e| bad(e.to_string()))?;
        let config: ModelConfig = serde_json::from_value(ck.config.clone())
            .map_err(|e| bad(format!("metadata `config` does not describe a loopgan model: {e}")))?;
        config.validate().map_err(|e| bad(format!("metadata `config`: {e}")))?;
        let names: Vec<String> = serde_json::from_str(meta("names")?)
            .map_err(|e| bad(format!("metadata `names` is not a JSON list of file names: {e}")))?;
        let num = |key: &str| -> Result<u64> {
            meta(key)?.parse().map_err(|_| bad(format!("metadata `{key}` = {:?} is not a number", ck.metadata[key])))
        };
        let checkpoint = CheckpointId {
            path: meta("checkpoint")?.clone(),
            crc32: meta("checkpoint_crc32")?.clone(),
            bytes: num("checkpoint_bytes")?,
            step: num("checkpoint_step")?,
        };
        let tensor = |name: &str| -> Result<(usize, Descriptors)> {
            match ck.tensors.get(name) {
                Some((shape, v)) if shape.len() == 2 && shape[1] > 0 => {
                    Ok((shape[0], Descriptors::new(shape[1], v.clone())?))
                }
                Some((shape, _)) => Err(bad(format!("tensor `{name}` has shape {shape:?}, expected [rows, values]"))),
                None => Err(bad(format!("tensor `{name}` is missing"))),
            }
        };
        let (n, references) = tensor("references")?;
        if n != names.len() {
            return Err(bad(format!("`references` has {n} rows for {} names", names.len())));
        }
        // each part's width and statistics
        let mut parts = Vec::new();
        for (k, recipe) in recipes.into_iter().enumerate() {
            let dim = source_width(recipe.source, &config);
            let stats = if recipe.standardise {
                let get = |what: &str| -> Result<Vec<f32>> {
                    let name = format!("stats.{k}.{what}");
                    match ck.tensors.get(&name) {
                        Some((s, v)) if s[..] == [dim] => Ok(v.clone()),
                        Some((s, _)) => Err(bad(format!("tensor `{name}` has shape {s:?}, expected [{dim}]"))),
                        None => Err(bad(format!("tensor `{name}` is missing"))),
                    }
                };
                Some(Stats { mean: get("mean")?, scale: get("scale")? })
            } else {
                None
            };
            parts.push(Part { recipe, dim, stats });
        }
        if parts.iter().map(|p| p.dim).sum::<usize>() != references.dim {
            return Err(bad(format!(
                "`references` rows have {} values, the parts of {method} {}",
                references.dim,
                parts.iter().map(|p| p.dim).sum::<usize>()
            )));
        }
        let projection = match (ck.tensors.contains_key("projection"), ck.tensors.contains_key("projected")) {
            (false, false) => None,
            (true, true) => {
                let (k, basis) = tensor("projection")?;
                let (np, projected) = tensor("projected")?;
                if basis.dim != references.dim || np != n || projected.dim != k {
                    return Err(bad(format!(
                        "`projection` [{k}, {}] and `projected` [{np}, {}] do not fit `references` [{n}, {}]",
                        basis.dim, projected.dim, references.dim
                    )));
                }
                Some(Projection { basis, references: projected })
            }
            _ => return Err(bad("one of `projection` and `projected` is missing".into())),
        };
        let map = Map {
            method,
            checkpoint,
            config,
            names,
            reference_dir: meta("reference_dir")?.clone(),
            parts,
            references,
            projection,
        };
        map.validate().map_err(|e| bad(format!("{e}; rebuild the map with `loopgan index`")))?;
        Ok(map)
    }
}

/// Refuses references that a map cannot match against, naming the frames: descriptors of zeros
/// (a standardised descriptor of frames that do not differ is 0), or frames that all give the
/// same descriptor.
fn refuse_degenerate(refs: &Descriptors, names: &[String], method: &str) -> Result<()> {
    let zero: Vec<&str> =
        (0..refs.len()).filter(|&i| checks::row_length(refs.row(i)) == 0.0).map(|i| names[i].as_str()).collect();
    let all = "the reference frames do not differ, and a map of them could not tell one place from another; index \
               the frames of a route";
    if zero.len() == refs.len() {
        return Err(Error::Invalid(format!("every reference frame gives a {method} descriptor of zeros: {all}")));
    }
    if !zero.is_empty() {
        let shown: Vec<&str> = zero.iter().take(5).copied().collect();
        return Err(Error::Invalid(format!(
            "{} reference frame{} ({}{}) {} a {method} descriptor of zeros, which matches nothing; leave them out \
             (--frames), or index with another --method",
            zero.len(),
            if zero.len() == 1 { "" } else { "s" },
            shown.join(", "),
            if zero.len() > shown.len() { ", …" } else { "" },
            if zero.len() == 1 { "gives" } else { "give" }
        )));
    }
    if checks::all_same(refs) {
        return Err(Error::Invalid(format!(
            "all {} reference frames give the same {method} descriptor: {all}",
            refs.len()
        )));
    }
    Ok(())
}
