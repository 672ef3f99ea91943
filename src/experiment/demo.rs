//! `loopgan demo`: the experiment on the embedded default — the synthetic two-season
//! route ([`crate::data::synth`]) — trained with the default recipe's settings
//! ([`crate::train::recipe::Recipe::loopgan`], what `loopgan experiment` trains on real
//! frames) on a smaller model, so that it trains in a few minutes on a 2-core machine.

use super::{Experiment, Split};
use crate::data::synth::{self, SynthConfig};
use crate::data::FrameRange;
use crate::error::{Error, Result};
use crate::tensor::Backend;
use crate::train::session::{Settings, TrainSpec};
use std::path::Path;

/// Default length of training, in nominal minutes (see [`STEPS_PER_MINUTE`]).
pub const MINUTES: f64 = 6.0;

/// Training steps per nominal minute. The demo trains a fixed number of steps, not for a
/// wall-clock time, so the CPU backend (deterministic) gives the same model and report on
/// every run, however busy the machine; 250 steps take about a minute on a busy 2-core
/// machine and about 40 s on an idle one.
pub const STEPS_PER_MINUTE: f64 = 250.0;

/// The route: 500 test frames, 300 validation frames, then 1000 summer and 1000 winter
/// training frames.
pub const ROUTE: SynthConfig = SynthConfig { frames: 2800, width: 64, height: 32, channels: 1, seed: 1 };

/// The split of [`ROUTE`].
pub const SPLIT: Split = Split {
    test: FrameRange { first: 1, last: 500 },
    val: FrameRange { first: 501, last: 800 },
    train_a: FrameRange { first: 801, last: 1800 },
    train_b: FrameRange { first: 1801, last: 2800 },
};

/// Renders the route into `out/route` and describes the experiment: the default recipe's
/// settings on a base-16 model (F 256, batch 16) at the route's 64×32 grey, trained for
/// `minutes` × [`STEPS_PER_MINUTE`] steps on `backend`, the checkpoint chosen on the
/// validation frames every 100 steps.
pub fn prepare(out: &Path, backend: Backend, minutes: f64) -> Result<Experiment> {
    let minutes = super::check_minutes(minutes)?;
    if out.join("checkpoint.safetensors").exists() {
        return Err(Error::File {
            path: out.display().to_string(),
            msg: "already holds a demo run; remove it or choose another --out".into(),
        });
    }
    let route = out.join("route");
    synth::write(&ROUTE, &route)?;
    let train = TrainSpec {
        a: route.join("summer"),
        b: route.join("winter"),
        out: out.to_path_buf(),
        size: Some((ROUTE.width, ROUTE.height)),
        channels: Some(ROUTE.channels),
        base_channels: Some(16),
        feature_dim: Some(256),
        steps: Some((minutes * STEPS_PER_MINUTE).round().max(1.0) as u64),
        settings: Settings { batch: Some(16), ..Settings::default() },
        init: None,
        resume: false,
        backend,
        frames_a: Some(SPLIT.train_a),
        frames_b: Some(SPLIT.train_b),
        skip_bad: false,
        sample_every: 250,
        checkpoint_every: 250,
        val: Some(SPLIT.val),
        eval_every: 100,
        time_limit: None,
    };
    Ok(Experiment { train, split: SPLIT, seqs: vec![1, 5, 10, 20], ds: vec![5, 10, 20], tolerance: 1, quantise: false })
}
