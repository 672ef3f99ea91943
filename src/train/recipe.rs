//! Recipes: named sets of training settings and model sizes. `paper` is the paper's
//! (Latif et al.: DiscoGAN's BCE, MSE cycle terms with λ = 1, Adam 2e-4, batch 64,
//! base 64); `loopgan` is the project's default, the recipe that measured best on the
//! dev split of real Nordland frames with checkpoints chosen on validation frames
//! (benches/ACCURACY.md). Every setting a flag gives overrides the recipe's.

use super::augment::Policy;
use super::place::{PlaceLoss, PlaceOptions};
use super::TrainOptions;

/// A recipe: training options and model sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    pub name: RecipeName,
    pub options: TrainOptions,
    /// w: channel counts w, 2w, 4w, 8w.
    pub base_channels: usize,
    /// F: the descriptor length.
    pub feature_dim: usize,
    /// Steps of a run that gives neither `--steps` nor `--minutes`.
    pub steps: u64,
}

/// The recipes by name; `loopgan` is the default.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecipeName {
    /// The project's best on real frames ([`Recipe::loopgan`]).
    #[default]
    Loopgan,
    /// Latif et al.'s DiscoGAN recipe ([`Recipe::paper`]).
    Paper,
}

impl RecipeName {
    /// `loopgan` or `paper`.
    pub fn name(self) -> &'static str {
        match self {
            RecipeName::Loopgan => "loopgan",
            RecipeName::Paper => "paper",
        }
    }

    /// The recipe of this name.
    pub fn recipe(self) -> Recipe {
        match self {
            RecipeName::Loopgan => Recipe::loopgan(),
            RecipeName::Paper => Recipe::paper(),
        }
    }
}

impl Recipe {
    /// The paper's recipe: DiscoGAN's BCE, MSE cycle terms with λ = 1, Adam 2e-4, batch 64, base 64.
    pub fn paper() -> Recipe {
        Recipe {
            name: RecipeName::Paper,
            options: TrainOptions::default(),
            base_channels: 64,
            feature_dim: 512,
            steps: 1000,
        }
    }

    /// The project's default recipe, chosen on the validation frames of the dev split
    /// (benches/ACCURACY.md): the paper's losses with DiffAugment (colour, translation,
    /// cutout) on every discriminator input, the structure term at weight 1 and the
    /// discriminators at a quarter of the generators' learning rate (5e-5), which keep the
    /// discriminators from memorising 780–900 frames a season; a quarter of the real training
    /// frames darkened ([`super::exposure`]), so that a route whose training frames hold few
    /// dark ones still translates its tunnels dark; the place term at weight 3 with the
    /// multi-similarity loss ([`super::place`]: a place head on `d_a` trained from the summer
    /// route's order, which also lifts `d_a`'s own descriptors); base 32, F 512, batch 32, for
    /// 1500 steps (10–17 minutes on 2 cores at Nordland's 64×32).
    pub fn loopgan() -> Recipe {
        Recipe {
            name: RecipeName::Loopgan,
            options: TrainOptions {
                batch: 32,
                d_lr: 5e-5,
                augment: Policy::ALL,
                structure_weight: 1.0,
                darken: 0.25,
                place: PlaceOptions { weight: 3.0, loss: PlaceLoss::Ms, ..PlaceOptions::OFF },
                ..TrainOptions::default()
            },
            base_channels: 32,
            feature_dim: 512,
            steps: 1500,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        use clap::ValueEnum;
        for n in RecipeName::value_variants() {
            assert_eq!(n.recipe().name, *n);
            assert_eq!(RecipeName::from_str(n.name(), false), Ok(*n));
            assert_eq!(serde_json::to_value(n).unwrap(), serde_json::json!(n.name()));
        }
        assert!(RecipeName::from_str("cyclegan", false).is_err());
        assert!(serde_json::from_value::<RecipeName>(serde_json::json!("cyclegan")).is_err());
        assert_eq!(RecipeName::default(), RecipeName::Loopgan);
        assert_eq!(Recipe::paper().options, TrainOptions::default());
    }
}
