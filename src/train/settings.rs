//! A run's training settings as one typed record: what the flags give (None: not given),
//! what a checkpoint's config records of its run (the same keys, read back by serde), how
//! the two and the recipe resolve into the options the run trains with, and the one rule
//! that gives the model its place head ([`Settings::place_head`]).

use super::augment::Policy;
use super::place::{PlaceLoss, PlaceOptions, PLACE_DIM};
use super::recipe::{Recipe, RecipeName};
use super::{GanLoss, Recon, TrainOptions};
use crate::data::FrameRange;
use crate::error::{Error, Result};
use crate::nn::model::ModelConfig;
use crate::nn::optim::{OptimizerKind, OptimizerName};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Training and place head settings, the flags' record from `loopgan train` to the
/// checkpoint; None: from the resumed run's checkpoint, else from the recipe. In a
/// checkpoint's config every one is given (the run's resolved settings) but the head's layer
/// and pooling, which the model's own keys record ([`Settings::place_head`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// `loopgan` (the default) or `paper`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recipe: Option<RecipeName>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batch: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub optimizer: Option<OptimizerName>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f32>,
    /// The discriminators' learning rate (default: the generators').
    #[serde(skip_serializing_if = "Option::is_none")]
    pub d_lr: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gan_loss: Option<GanLoss>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cycle_weight: Option<f32>,
    /// The cycle and identity distance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recon: Option<Recon>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity_weight: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pool: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub augment: Option<Policy>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub structure_weight: Option<f32>,
    /// The fraction of real training frames darkened.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub darken: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_weight: Option<f32>,
    /// p: the place term's positives are frames within ±p.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_window: Option<usize>,
    /// q: its negatives are frames at least q apart.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_gap: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_temperature: Option<f32>,
    /// The place term's loss (absent: supcon, all runs saved before it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_loss: Option<PlaceLoss>,
    /// Cycle reconstructions as positives of their frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_translation: Option<bool>,
    /// The place term alone, the generators frozen.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub place_only: Option<bool>,
    /// The encoder layer a new place head reads (3 or 4; None: 4). A checkpoint records it as
    /// its model's (`ModelConfig::place_layer`), not here: a model that has a head keeps it.
    #[serde(skip)]
    pub place_layer: Option<usize>,
    /// Whether a new place head reads its layer averaged over space (None: flattened). As
    /// `place_layer`, recorded as the model's (`ModelConfig::place_pool`).
    #[serde(skip)]
    pub place_pool: Option<bool>,
}

/// What a checkpoint's config records of its run, beside the model's own keys: the resolved
/// settings, the folders, the frames it trained and validates on, its step total, and (in
/// `best.safetensors`) the validation row it holds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RunRecord {
    #[serde(flatten)]
    pub settings: Settings,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub a: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub b: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_a: Option<FrameRange>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames_b: Option<FrameRange>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val: Option<FrameRange>,
    /// The validation's ground truth (folders not frame-aligned), as [`crate::place::ground_truth::Source::describe`] names it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_truth: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_step: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_score: Option<f64>,
    /// The kept row's collapse measure ([`crate::place::collapse::Collapse`]), so that a resumed
    /// run knows whether its best had collapsed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_spread: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_structure: Option<f64>,
}

impl RunRecord {
    /// The record in a checkpoint's config (`path` names it in the error).
    pub fn from_config(config: &serde_json::Value, path: &std::path::Path) -> Result<RunRecord> {
        serde_json::from_value(config.clone()).map_err(|e| Error::File {
            path: path.display().to_string(),
            msg: format!("the config's training settings do not read back ({e}); use a checkpoint written by loopgan"),
        })
    }

    /// As checkpoint config keys.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("a run record always serialises")
    }
}

impl Settings {
    /// The recipe: the flag's, else the resumed run's, else `paper` for a resumed run that
    /// predates recipes (its settings were the paper's), else the default.
    /// A resumed run keeps its recipe: a `--recipe` that names another is refused.
    pub fn recipe(&self, saved: Option<&Settings>) -> Result<Recipe> {
        let saved_name = saved.map(|s| s.recipe.unwrap_or(RecipeName::Paper));
        if let (Some(given), Some(saved)) = (self.recipe, saved_name) {
            if given != saved {
                return Err(Error::Invalid(format!(
                    "--recipe {} differs from the resumed run's recipe {}; drop --recipe \
                     (single flags still override single settings) or start a new run in another --out",
                    given.name(),
                    saved.name()
                )));
            }
        }
        Ok(self.recipe.or(saved_name).unwrap_or_default().recipe())
    }

    /// Fills what is None from `saved` (a resumed run's settings), then from the recipe; a
    /// setting a resumed run's config lacks predates that setting, so it is off.
    pub fn resolve(&self, saved: Option<&Settings>) -> Result<TrainOptions> {
        let d = self.recipe(saved)?.options;
        // the recipe's weight, or off for a resumed run saved before the setting existed
        let resumed = saved.is_some();
        let weight = |recipe: f32| if resumed { 0.0 } else { recipe };
        let s = saved.copied().unwrap_or_default();
        let lr = self.lr.or(s.lr).unwrap_or(d.optimizer.lr());
        let wd = self.weight_decay.or(s.weight_decay).unwrap_or(d.optimizer.weight_decay());
        let options = TrainOptions {
            batch: self.batch.or(s.batch).unwrap_or(d.batch),
            optimizer: OptimizerKind::new(self.optimizer.or(s.optimizer).unwrap_or(d.optimizer.rule()), lr, wd),
            // `--lr` alone sets both; a run saved before d_lr existed trained both at lr
            d_lr: self.d_lr.or(s.d_lr).unwrap_or(if self.lr.is_some() || resumed { lr } else { d.d_lr }),
            gan_loss: self.gan_loss.or(s.gan_loss).unwrap_or(d.gan_loss),
            cycle_weight: self.cycle_weight.or(s.cycle_weight).unwrap_or(d.cycle_weight),
            recon: self.recon.or(s.recon).unwrap_or(d.recon),
            identity_weight: self.identity_weight.or(s.identity_weight).unwrap_or(weight(d.identity_weight)),
            pool: self.pool.or(s.pool).unwrap_or(if resumed { 0 } else { d.pool }),
            augment: self.augment.or(s.augment).unwrap_or(if resumed { Policy::NONE } else { d.augment }),
            structure_weight: self.structure_weight.or(s.structure_weight).unwrap_or(weight(d.structure_weight)),
            darken: self.darken.or(s.darken).unwrap_or(weight(d.darken)),
            place: PlaceOptions {
                weight: self.place_weight.or(s.place_weight).unwrap_or(weight(d.place.weight)),
                window: self.place_window.or(s.place_window).unwrap_or(d.place.window),
                gap: self.place_gap.or(s.place_gap).unwrap_or(d.place.gap),
                temperature: self.place_temperature.or(s.place_temperature).unwrap_or(d.place.temperature),
                // a resumed run saved before the choice existed trained the supervised-contrastive loss
                loss: self.place_loss.or(s.place_loss).unwrap_or(if resumed {
                    PlaceLoss::Supcon
                } else {
                    d.place.loss
                }),
                translation: self.place_translation.or(s.place_translation).unwrap_or(!resumed && d.place.translation),
                only: self.place_only.or(s.place_only).unwrap_or(false),
            },
            seed: self.seed.or(s.seed).unwrap_or(d.seed),
        };
        if let (Some(t), PlaceLoss::Ms) = (self.place_temperature, options.place.loss) {
            return Err(Error::Invalid(format!(
                "--place-temperature {t} is the supcon loss's temperature, and this run's place loss is ms \
                 (the multi-similarity loss has none); add --place-loss supcon, or drop --place-temperature"
            )));
        }
        Ok(options)
    }

    /// The resolved settings, every one given (what a checkpoint records).
    pub fn resolved(recipe: &Recipe, o: &TrainOptions) -> Settings {
        Settings {
            recipe: Some(recipe.name),
            seed: Some(o.seed),
            batch: Some(o.batch),
            optimizer: Some(o.optimizer.rule()),
            lr: Some(o.optimizer.lr()),
            d_lr: Some(o.d_lr),
            weight_decay: Some(o.optimizer.weight_decay()),
            gan_loss: Some(o.gan_loss),
            cycle_weight: Some(o.cycle_weight),
            recon: Some(o.recon),
            identity_weight: Some(o.identity_weight),
            pool: Some(o.pool),
            augment: Some(o.augment),
            structure_weight: Some(o.structure_weight),
            darken: Some(o.darken),
            place_weight: Some(o.place.weight),
            place_window: Some(o.place.window),
            place_gap: Some(o.place.gap),
            // the supcon loss's alone (the multi-similarity loss has no temperature)
            place_temperature: (o.place.loss == PlaceLoss::Supcon).then_some(o.place.temperature),
            place_loss: Some(o.place.loss),
            place_translation: Some(o.place.translation),
            place_only: Some(o.place.only),
            // the model's config records the head
            place_layer: None,
            place_pool: None,
        }
    }

    /// The model's place head (`place_dim`, `place_layer` and `place_pool` of `config`, the
    /// model the run starts from) by one rule:
    /// - where the place term is on (`place`) and the model has no head (a fresh model, or an
    ///   `--init` checkpoint without one), a new head of [`PLACE_DIM`] values reading
    ///   `place_layer` (None: enc4), flattened or (`place_pool`) averaged over space;
    /// - a model that has a head (`--init`, `--resume`) keeps it, and a `--place-layer` or
    ///   `--place-pool` that contradicts it is refused;
    /// - a resumed run (`resumed`: its run folder and checkpoint) without a head is refused
    ///   the place term, which would need a new head mid-run;
    /// - `--place-layer` and `--place-pool` without the place term are refused.
    pub fn place_head(
        &self,
        place: &PlaceOptions,
        mut config: ModelConfig,
        resumed: Option<(&Path, &Path)>,
    ) -> Result<ModelConfig> {
        if place.on() && config.place_dim == 0 {
            if let Some((out, checkpoint)) = resumed {
                return Err(Error::Invalid(format!(
                    "the resumed run in {} was trained without a place head, which --place-weight needs; \
                     resume it without the place flags, or start a new run in another --out with --init {}",
                    out.display(),
                    checkpoint.display()
                )));
            }
            config.place_dim = PLACE_DIM;
            config.place_layer = self.place_layer.unwrap_or(4);
            config.place_pool = self.place_pool.unwrap_or(false);
        }
        match self.place_pool {
            Some(_) if !place.on() => return Err(Error::Invalid(
                "--place-pool says how the place head reads its layer; it needs the place term (--place-weight > 0)"
                    .into(),
            )),
            Some(p) if p != config.place_pool => {
                return Err(Error::Invalid(format!(
                    "--place-pool {} differs from the checkpoint's place head, which reads its layer {}; drop the \
                     flag, or start a new run without --init / --resume",
                    if p { "on" } else { "off" },
                    if config.place_pool { "averaged over space" } else { "flattened" }
                )))
            }
            _ => {}
        }
        match self.place_layer {
            Some(_) if !place.on() => {
                return Err(Error::Invalid(
                    "--place-layer says which encoder layer the place head reads; it needs the place term \
                     (--place-weight > 0)"
                        .into(),
                ))
            }
            Some(l) if l != config.place_layer => {
                return Err(Error::Invalid(format!(
                    "--place-layer {l} differs from the checkpoint's place head, which reads enc{}; drop the flag, \
                     or start a new run without --init / --resume",
                    config.place_layer
                )))
            }
            _ => {}
        }
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record written from resolved settings reads back equal, keeps the names the flags
    /// use, and a config with a misspelt value is an error that names the file.
    #[test]
    fn a_record_round_trips_through_a_checkpoint_config() {
        let recipe = Recipe::loopgan();
        let settings = Settings::resolved(&recipe, &recipe.options);
        let record = RunRecord {
            settings,
            a: Some("summer".into()),
            frames_a: Some("3:40".parse().unwrap()),
            steps: Some(1500),
            ..RunRecord::default()
        };
        let mut json = record.to_json();
        assert_eq!(json["recipe"], "loopgan");
        assert_eq!(json["optimizer"], "adam");
        assert_eq!(json["gan_loss"], "bce");
        assert_eq!(json["recon"], "mse");
        assert_eq!(json["augment"], "color,translation,cutout");
        assert_eq!(json["frames_a"], "3:40");
        assert!(json.get("frames_b").is_none() && json.get("val_step").is_none());
        // a model's own keys beside the record are ignored
        json["image_width"] = serde_json::json!(64);
        let back = RunRecord::from_config(&json, std::path::Path::new("ck.safetensors")).unwrap();
        assert_eq!(back, record);
        assert_eq!(back.settings.resolve(None).unwrap(), recipe.options);
        json["gan_loss"] = serde_json::json!("wgan");
        let e = RunRecord::from_config(&json, std::path::Path::new("ck.safetensors")).unwrap_err().to_string();
        assert!(e.contains("ck.safetensors") && e.contains("wgan"), "{e}");
    }

    /// A fresh run takes the recipe's place term (weight 3, multi-similarity); a resumed run
    /// saved before the loss could be chosen keeps the supervised-contrastive loss it trained,
    /// and one saved before the place term existed keeps it off.
    #[test]
    fn the_place_loss_of_a_resumed_run_is_the_one_it_trained() {
        let fresh = Settings::default().resolve(None).unwrap().place;
        assert_eq!((fresh.weight, fresh.loss), (3.0, PlaceLoss::Ms));
        let with_head = Settings { place_weight: Some(1.0), ..Settings::default() };
        let resumed = Settings::default().resolve(Some(&with_head)).unwrap().place;
        assert_eq!((resumed.weight, resumed.loss), (1.0, PlaceLoss::Supcon));
        let before = Settings::default().resolve(Some(&Settings::default())).unwrap().place;
        assert_eq!(before.weight, 0.0, "a run saved before the place term resumes without it");
        let chosen = Settings { place_loss: Some(PlaceLoss::Ms), ..with_head };
        assert_eq!(Settings::default().resolve(Some(&chosen)).unwrap().place.loss, PlaceLoss::Ms);
        // a temperature is the supcon loss's: refused with ms, taken with supcon
        let tau = Settings { place_temperature: Some(0.2), ..Settings::default() };
        let e = tau.resolve(None).unwrap_err().to_string();
        assert!(e.contains("--place-temperature 0.2") && e.contains("--place-loss supcon"), "{e}");
        let supcon = Settings { place_loss: Some(PlaceLoss::Supcon), ..tau };
        assert_eq!(supcon.resolve(None).unwrap().place.temperature, 0.2);
    }

    /// The place head's one rule: a new head where the place term is on and the model has none
    /// (the flags' layer and pooling), a model's own head kept, a flag that contradicts it, a
    /// head flag without the place term and a resumed run without a head refused.
    #[test]
    fn the_place_head_is_new_kept_or_refused() {
        let body = ModelConfig::without_place_head(1, (32, 32), 4, 16);
        let on = PlaceOptions { weight: 1.0, only: false, ..Recipe::loopgan().options.place };
        let off = PlaceOptions { weight: 0.0, ..on };
        let none = Settings::default();
        let flags = Settings { place_layer: Some(3), place_pool: Some(true), ..none };
        let new = flags.place_head(&on, body, None).unwrap();
        assert_eq!((new.place_dim, new.place_layer, new.place_pool), (PLACE_DIM, 3, true));
        let plain = none.place_head(&on, body, None).unwrap();
        assert_eq!((plain.place_dim, plain.place_layer, plain.place_pool), (PLACE_DIM, 4, false));
        assert_eq!(none.place_head(&off, body, None).unwrap(), body, "no place term, no head");
        let run = (Path::new("run"), Path::new("run/checkpoint.safetensors"));
        assert_eq!(none.place_head(&on, new, Some(run)).unwrap(), new, "a resumed head is kept");
        assert_eq!(flags.place_head(&on, new, None).unwrap(), new, "flags that agree with it are taken");
        let refused = |s: Settings, place: &PlaceOptions, model: ModelConfig, resumed| {
            s.place_head(place, model, resumed).unwrap_err().to_string()
        };
        let e = refused(Settings { place_layer: Some(4), ..none }, &on, new, None);
        assert!(e.contains("--place-layer 4 differs") && e.contains("reads enc3"), "{e}");
        let e = refused(Settings { place_pool: Some(false), ..none }, &on, new, None);
        assert!(e.contains("--place-pool off differs") && e.contains("averaged over space"), "{e}");
        let e = refused(Settings { place_layer: Some(3), ..none }, &off, body, None);
        assert!(e.contains("--place-layer says") && e.contains("--place-weight > 0"), "{e}");
        let e = refused(flags, &off, body, None);
        assert!(e.contains("--place-pool says"), "{e}");
        let e = refused(none, &on, body, Some(run));
        assert!(e.contains("resumed run in run") && e.contains("--init run/checkpoint.safetensors"), "{e}");
    }
}
