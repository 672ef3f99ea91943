//! The methods that need a checkpoint (`loopgan eval`, DESIGN.md §6): winter
//! queries translated into summer by `g_ba`, then `pixel-generated` (their pixels
//! against the references'), `gan-features` (`d_a.fc1` descriptors of translated
//! queries against those of the references, at each sequence length) and
//! `seqslam-generated` (SeqSLAM on the translated queries) — reported beside the
//! baselines on the same frames.

use super::baseline::{self, Config, Outcome};
use super::Descriptors;
use crate::error::Result;
use crate::infer::{self, Direction};
use crate::nn::model::Gan;
use crate::train::session;
use std::path::Path;

/// All six methods on the frame pair of `cfg` with the model of `checkpoint`.
pub fn run(checkpoint: &Path, cfg: &Config) -> Result<Outcome> {
    let f = baseline::load_checked(cfg)?;
    let mut results = baseline::methods(&f, cfg)?;
    let (mut gan, _) = Gan::load(checkpoint, cfg.backend)?;
    let load = |dir: &Path, gan: &Gan| -> Result<crate::train::Domain> {
        let (d, _, _) = session::load_for_model(dir, &gan.config, cfg.frames, cfg.skip_bad)?;
        Ok(d.select(&f.kept))
    };
    let (queries, refs) = (load(&cfg.query, &gan)?, load(&cfg.reference, &gan)?);
    let mut translated = queries.clone();
    translated.data = infer::translate_all(&mut gan, Direction::BToA, &queries)?;

    let [_, h, w] = gan.config.image_shape();
    let grey = |d: &crate::train::Domain| Descriptors { dim: h * w, data: d.grey_pixels() };
    let (tq, tr) = (grey(&translated), grey(&refs));
    results.extend(baseline::cosine_method("pixel-generated", &tq, &tr, &cfg.seqs, cfg.tolerance, cfg.backend)?);
    let dim = gan.config.feature_dim;
    let fq = Descriptors { dim, data: infer::describe_all(&mut gan, true, &translated)? };
    let fr = Descriptors { dim, data: infer::describe_all(&mut gan, true, &refs)? };
    results.extend(baseline::cosine_method("gan-features", &fq, &fr, &cfg.seqs, cfg.tolerance, cfg.backend)?);
    results.extend(baseline::seqslam_method(
        "seqslam-generated",
        &tq,
        &tr,
        (h, w),
        &cfg.ds,
        cfg.tolerance,
        cfg.backend,
    )?);

    let setting = format!(
        "Checkpoint `{}` ({}x{}x{}, base {}, features {}); queries `{}` translated by g_ba, references `{}`{}; backend {}",
        checkpoint.display(),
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
