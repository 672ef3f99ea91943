//! The methods that need a checkpoint (`loopgan eval`, DESIGN.md §6): winter
//! queries translated into summer by `g_ba`, then `pixel-generated` (their pixels
//! against the references'), `gan-features` (`d_a.fc1` descriptors of translated
//! queries against those of the references, at each sequence length) and
//! `seqslam-generated` (SeqSLAM on the translated queries) — reported beside the
//! baselines on the same frames.

use super::baseline::{self, Config, MethodResult, Outcome};
use super::Descriptors;
use crate::error::Result;
use crate::infer::{self, Direction};
use crate::nn::model::Gan;
use crate::train::{session, Domain};
use std::path::Path;

/// Frame-aligned queries and references at a model's size and channels, in [−1, 1]:
/// the frames `f` kept (after the motion filter).
pub fn load_domains(gan: &Gan, cfg: &Config, f: &baseline::Frames) -> Result<(Domain, Domain)> {
    let load = |dir: &Path| session::load_at(dir, &gan.config, cfg.frames, cfg.skip_bad, &f.kept);
    Ok((load(&cfg.query)?, load(&cfg.reference)?))
}

/// The methods that need the model, on frame-aligned `queries` (winter, translated by
/// `g_ba`) and `refs` (summer), at the sequence lengths `seqs` (cosine methods) and `ds`
/// (SeqSLAM).
pub fn methods(
    gan: &mut Gan,
    queries: &Domain,
    refs: &Domain,
    (seqs, ds): (&[usize], &[usize]),
    tolerance: usize,
    backend: crate::Backend,
) -> Result<Vec<MethodResult>> {
    let mut translated = queries.clone();
    translated.data = infer::translate_all(gan, Direction::BToA, queries)?;
    let [_, h, w] = gan.config.image_shape();
    let grey = |d: &Domain| Descriptors { dim: h * w, data: d.grey_pixels() };
    let (tq, tr) = (grey(&translated), grey(refs));
    let mut results = baseline::cosine_method("pixel-generated", &tq, &tr, seqs, tolerance, backend)?;
    let dim = gan.config.feature_dim;
    let fq = Descriptors { dim, data: infer::describe_all(gan, true, &translated)? };
    let fr = Descriptors { dim, data: infer::describe_all(gan, true, refs)? };
    results.extend(baseline::cosine_method("gan-features", &fq, &fr, seqs, tolerance, backend)?);
    results.extend(baseline::seqslam_method("seqslam-generated", &tq, &tr, (h, w), ds, tolerance, backend)?);
    Ok(results)
}

/// All six methods on the frame pair of `cfg` with the model of `checkpoint`.
pub fn run(checkpoint: &Path, cfg: &Config) -> Result<Outcome> {
    let f = baseline::load_checked(cfg)?;
    let mut results = baseline::methods(&f, cfg)?;
    let (mut gan, ckpt) = Gan::load(checkpoint, cfg.backend)?;
    let (queries, refs) = load_domains(&gan, cfg, &f)?;
    results.extend(methods(&mut gan, &queries, &refs, (&cfg.seqs, &cfg.ds), cfg.tolerance, cfg.backend)?);
    let [_, h, w] = gan.config.image_shape();
    let dim = gan.config.feature_dim;

    let setting = format!(
        "Checkpoint `{}` (step {}{}; {}x{}x{}, base {}, features {}); queries `{}` translated by g_ba, references `{}`{}; backend {}",
        checkpoint.display(),
        ckpt.step,
        ckpt.config
            .get("val_score")
            .and_then(|v| v.as_f64())
            .map(|v| format!(", chosen on validation frames {} with score {v:.3}", ckpt.config["val"].as_str().unwrap_or("?")))
            .unwrap_or_default(),
        gan.config.image_channels,
        h,
        w,
        gan.config.base_channels,
        dim,
        cfg.query.display(),
        cfg.reference.display(),
        cfg.frames.map(|r| format!(", frames {}:{}", r.first, r.last)).unwrap_or_default(),
        cfg.backend,
    );
    let (report, files) = baseline::write_outputs(&cfg.out, &f, cfg.tolerance, &results, &setting)?;
    let skipped = f.query.skipped.len() + f.reference.skipped.len();
    Ok(Outcome { report, results, files, skipped })
}
