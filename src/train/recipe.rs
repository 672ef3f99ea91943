//! Recipes: named sets of training settings and model sizes. `paper` is the paper's
//! (DESIGN.md §5: DiscoGAN's BCE, MSE cycle terms with λ = 1, Adam 2e-4, batch 64,
//! base 64); `loopgan` is the project's default, the recipe that measured best on the
//! dev split of real Nordland frames with checkpoints chosen on validation frames
//! (README "Training recipe"). Every setting a flag gives overrides the recipe's.

use super::augment::Policy;
use super::TrainOptions;
use crate::error::{Error, Result};

/// A recipe: training options and model sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    pub name: &'static str,
    pub options: TrainOptions,
    /// w: channel counts w, 2w, 4w, 8w.
    pub base_channels: usize,
    /// F: the descriptor length.
    pub feature_dim: usize,
    /// Steps of a run that gives neither `--steps` nor `--minutes`.
    pub steps: u64,
}

/// The recipe names, the default first.
pub const NAMES: [&str; 2] = ["loopgan", "paper"];

impl Recipe {
    /// The paper's recipe (DESIGN.md §5).
    pub fn paper() -> Recipe {
        Recipe { name: "paper", options: TrainOptions::default(), base_channels: 64, feature_dim: 512, steps: 1000 }
    }

    /// The project's default recipe, chosen on the validation frames of the dev split
    /// (README "Training recipe"): the paper's losses with DiffAugment (colour, translation,
    /// cutout) on every discriminator input, the structure term at weight 1 and the
    /// discriminators at a quarter of the generators' learning rate (5e-5), which keep the
    /// discriminators from memorising 780–900 frames a season; base 32, F 512, batch 32, for
    /// 1500 steps (10–17 minutes on 2 cores at Nordland's 64×32).
    pub fn loopgan() -> Recipe {
        Recipe {
            name: "loopgan",
            options: TrainOptions {
                batch: 32,
                d_lr: 5e-5,
                augment: Policy::ALL,
                structure_weight: 1.0,
                ..TrainOptions::default()
            },
            base_channels: 32,
            feature_dim: 512,
            steps: 1500,
        }
    }

    /// The recipe called `name`.
    pub fn from_name(name: &str) -> Result<Recipe> {
        match name {
            "paper" => Ok(Recipe::paper()),
            "loopgan" => Ok(Recipe::loopgan()),
            other => Err(Error::Invalid(format!("unknown recipe {other:?}: use {}", NAMES.join(" or ")))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for n in NAMES {
            assert_eq!(Recipe::from_name(n).unwrap().name, n);
        }
        let e = Recipe::from_name("cyclegan").unwrap_err().to_string();
        assert!(e.contains("loopgan or paper"), "{e}");
        assert_eq!(Recipe::paper().options, TrainOptions::default());
    }
}
