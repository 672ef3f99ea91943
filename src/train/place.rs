//! The place objective: `d_a`'s place head trained to tell places apart from the summer
//! route's own order, with no summer↔winter pair.
//!
//! Each step draws, for every summer batch frame `i`, a frame 1..=p further along the route
//! (its positive). The head's outputs, each row to unit length, are compared by cosine /
//! τ; frames within ±p of each other are the same place (positives, several per row when
//! batch frames fall near each other), frames at least q apart are other places
//! (negatives), and the pairs between (p < |Δ| < q: near enough to look alike, too far to
//! call the same) take no part. The loss is the supervised-contrastive softmax
//! cross-entropy (Khosla et al. 2020) over each row, or with [`PlaceLoss::Ms`] the
//! multi-similarity loss (Wang et al. 2019) over the cosines, at its paper's settings with
//! its hard-pair mining.
//!
//! **The translation bridge** ([`PlaceOptions::translation`]): the cycle reconstruction
//! `g_ba(g_ab(a))` of each batch frame is the same place as the frame, so the head learns
//! to see through what `g_ba` paints, which is what a translated winter query is made of.
//! Its rows are matched against the real frames' rows by the same rule.

use crate::error::{Error, Result};
use crate::ops::{MultiSimilarity, SoftmaxCrossEntropy};
use crate::shape::L2_NORMALIZE_EPS;
use crate::tape::{Tape, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The width P of the place head.
pub const PLACE_DIM: usize = 128;

/// The place term's loss over each row of cosines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlaceLoss {
    /// The supervised-contrastive softmax cross-entropy of cosine / τ.
    Supcon,
    /// The multi-similarity loss of the cosines: α 2, β 50, λ 0.5, mining ε 0.1 (τ unused).
    Ms,
}

/// The place objective's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaceOptions {
    /// Its weight in the discriminators' loss (0: off, and the model has no head).
    pub weight: f32,
    /// p: frames within ±p in route order are the same place.
    pub window: usize,
    /// q: frames at least q apart are other places (q > p).
    pub gap: usize,
    /// τ, the temperature of the cosine logits (the supervised-contrastive loss's).
    pub temperature: f32,
    /// The loss over each row.
    pub loss: PlaceLoss,
    /// Whether the cycle reconstructions join as positives of their frames.
    pub translation: bool,
    /// Train the place head alone: no GAN terms, the generators left as they are (fresh, or
    /// as `--init` loaded them).
    pub only: bool,
}

impl PlaceOptions {
    /// Off (weight 0: no head, no term), with the other settings at their defaults: p 1, q 4,
    /// τ 0.1, the supervised-contrastive loss, no bridge, the best of the README's screen on
    /// validation frames.
    pub const OFF: PlaceOptions = PlaceOptions {
        weight: 0.0,
        window: 1,
        gap: 4,
        temperature: 0.1,
        loss: PlaceLoss::Supcon,
        translation: false,
        only: false,
    };

    /// Whether the model needs a place head.
    pub fn on(&self) -> bool {
        self.weight > 0.0 || self.only
    }

    /// Refuses settings that cannot train: p ≥ 1, q > p, τ positive and finite.
    pub fn check(&self) -> Result<()> {
        if self.window == 0 {
            return Err(Error::Invalid("--place-window 0 leaves no positive; give 1 or more frames".into()));
        }
        if self.gap <= self.window {
            return Err(Error::Invalid(format!(
                "--place-gap {} must be above --place-window {} (negatives are frames at least the gap apart)",
                self.gap, self.window
            )));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(Error::Invalid(format!(
                "--place-temperature {} is not usable; give a positive number (0.1 is usual)",
                self.temperature
            )));
        }
        if self.only && self.weight == 0.0 {
            return Err(Error::Invalid(
                "--place-only trains the place term alone, which --place-weight 0 turns off; give a weight > 0".into(),
            ));
        }
        Ok(())
    }

    /// For each batch frame `i` (an index into a route of `n` frames), a frame 1..=p away along
    /// the route (forwards, or backwards at the end), drawn from (seed, step, position).
    pub fn neighbours(&self, batch: &[usize], n: usize, seed: u64, step: u64) -> Vec<usize> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x91ACE);
        batch
            .iter()
            .map(|&i| {
                let off = rand::Rng::gen_range(&mut rng, 1..=self.window);
                if i + off < n {
                    i + off
                } else {
                    i.saturating_sub(off)
                }
            })
            .collect()
    }

    /// What pair (row frame `i`, column frame `j`) is: a positive within ±p, a negative at
    /// least q apart, else left out.
    pub fn pair(&self, i: usize, j: usize) -> Pair {
        match i.abs_diff(j) {
            d if d <= self.window => Pair::Positive,
            d if d >= self.gap => Pair::Negative,
            _ => Pair::LeftOut,
        }
    }

    /// The loss of rows `za` `[B, P]` (frames `rows`) against columns `zc` `[M, P]` (frames
    /// `cols`), both already of unit length, over their cosines: positives and left-out pairs
    /// by [`PlaceOptions::pair`], the left-out ones taking no part. A row with no negative
    /// left still counts (its loss is small).
    fn contrast(&self, t: &mut Tape, za: Var, zc: Var, rows: &[usize], cols: &[usize]) -> Result<Var> {
        let (mut sets, mut left_out) = (Vec::with_capacity(rows.len()), Vec::with_capacity(rows.len()));
        for &i in rows {
            let (mut set, mut out) = (Vec::new(), Vec::new());
            for (c, &j) in cols.iter().enumerate() {
                match self.pair(i, j) {
                    Pair::Positive => set.push(c),
                    Pair::LeftOut => out.push(c),
                    Pair::Negative => {}
                }
            }
            sets.push(set);
            left_out.push(out);
        }
        let pairs = SoftmaxCrossEntropy::sets(sets).excluding(left_out);
        match self.loss {
            PlaceLoss::Supcon => {
                let logits = t.similarity(za, zc, self.temperature)?;
                t.softmax_cross_entropy(logits, &pairs)
            }
            PlaceLoss::Ms => {
                let cosines = t.similarity(za, zc, 1.0)?;
                t.multi_similarity(cosines, &MultiSimilarity::paper(pairs, true))
            }
        }
    }

    /// The place term: head outputs `ha` `[B, P]` of the batch frames `batch`, `hn` of their
    /// neighbours `near`, and (with the bridge) `hr` of the batch frames' cycle
    /// reconstructions; each row to unit length. The batch rows against the neighbours, plus
    /// (bridge) the reconstructions' rows against the real frames, the two averaged.
    pub fn term(
        &self,
        t: &mut Tape,
        (ha, hn, hr): (Var, Var, Option<Var>),
        batch: &[usize],
        near: &[usize],
    ) -> Result<Var> {
        let unit = |t: &mut Tape, v: Var| t.l2_normalize(v, L2_NORMALIZE_EPS);
        let (za, zn) = (unit(t, ha)?, unit(t, hn)?);
        let route = self.contrast(t, za, zn, batch, near)?;
        let Some(hr) = hr else { return Ok(route) };
        let zr = unit(t, hr)?;
        let bridge = self.contrast(t, zr, za, batch, batch)?;
        let both = t.add(route, bridge)?;
        t.scale(both, 0.5)
    }
}

/// How the place term treats a pair of frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pair {
    Positive,
    Negative,
    LeftOut,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::{Backend, Tensor};

    /// `n` rows of `p` values of unit length, a pure function of `seed`.
    fn unit_rows(seed: usize, n: usize, p: usize) -> Vec<f32> {
        let v: Vec<f32> = (0..n * p).map(|k| ((k * 7 + seed * 13) % 11) as f32 - 5.0).collect();
        v.chunks(p)
            .flat_map(|r| {
                let n = r.iter().map(|x| x * x).sum::<f32>().sqrt();
                r.iter().map(move |x| x / n).collect::<Vec<_>>()
            })
            .collect()
    }

    /// The place term's loss of rows `a` (frames `rows`) against columns `c` (frames `cols`),
    /// each `[_, p]` of unit length, on the CPU.
    fn loss_of(o: &PlaceOptions, (a, c): (&[f32], &[f32]), rows: &[usize], cols: &[usize], p: usize) -> f64 {
        let mut t = Tape::new(Backend::Cpu);
        let za = t.input(Tensor::new(&[rows.len(), p], a.to_vec(), Backend::Cpu).unwrap());
        let zc = t.input(Tensor::new(&[cols.len(), p], c.to_vec(), Backend::Cpu).unwrap());
        let loss = o.contrast(&mut t, za, zc, rows, cols).unwrap();
        let v = t.value(loss).to_vec().unwrap()[0] as f64;
        v
    }

    /// The loss with pairs left out equals SupCon's `L_out` computed by hand in f64 over the
    /// pairs that take part: a left-out column is neither a positive nor in the denominator.
    #[test]
    fn left_out_pairs_take_no_part_in_the_loss() {
        let o = PlaceOptions { weight: 1.0, window: 2, gap: 10, temperature: 0.5, ..PlaceOptions::OFF };
        let (rows, cols) = ([0usize, 20, 39], [1usize, 5, 21, 40, 26]);
        let p = 3;
        let (a, c) = (unit_rows(1, rows.len(), p), unit_rows(2, cols.len(), p));
        let got = loss_of(&o, (&a, &c), &rows, &cols, p);
        let mut total = 0.0;
        for (r, &i) in rows.iter().enumerate() {
            let logit = |k: usize| (0..p).map(|d| a[r * p + d] as f64 * c[k * p + d] as f64).sum::<f64>() / 0.5;
            let taking: Vec<usize> = (0..cols.len()).filter(|&k| o.pair(i, cols[k]) != Pair::LeftOut).collect();
            let lse = taking.iter().map(|&k| logit(k).exp()).sum::<f64>().ln();
            let pos: Vec<usize> = (0..cols.len()).filter(|&k| o.pair(i, cols[k]) == Pair::Positive).collect();
            total += pos.iter().map(|&k| lse - logit(k)).sum::<f64>() / pos.len() as f64;
        }
        let want = total / rows.len() as f64;
        assert!((got - want).abs() <= 1e-5 + 1e-4 * want.abs(), "loss {got} against {want} by hand");
        // leaving out matters: the same columns with nothing left out give another value
        let unmasked = loss_of(&PlaceOptions { gap: 3, ..o }, (&a, &c), &rows, &cols, p);
        assert!((unmasked - want).abs() > 1e-3, "{unmasked} vs {want}: no pair was left out");
    }

    /// With [`PlaceLoss::Ms`] the term is the multi-similarity loss of the cosines (not over
    /// τ), mined, over the same pairs: the direct f64 loss over the same matrix.
    #[test]
    fn the_multi_similarity_loss_reads_the_cosines_and_the_same_pairs() {
        let o = PlaceOptions {
            weight: 1.0,
            window: 1,
            gap: 3,
            loss: PlaceLoss::Ms,
            temperature: 0.05,
            ..PlaceOptions::OFF
        };
        let (rows, cols) = ([0usize, 5, 9, 30], [1usize, 6, 4, 31, 10, 20]);
        let p = 4;
        let (a, c) = (unit_rows(1, rows.len(), p), unit_rows(2, cols.len(), p));
        let got = loss_of(&o, (&a, &c), &rows, &cols, p);
        let cos: Vec<f64> = (0..rows.len())
            .flat_map(|r| {
                let (a, c) = (&a, &c);
                (0..cols.len()).map(move |k| (0..p).map(|d| a[r * p + d] as f64 * c[k * p + d] as f64).sum::<f64>())
            })
            .collect();
        let of = |want: Pair| -> Vec<Vec<usize>> {
            rows.iter().map(|&i| (0..cols.len()).filter(|&k| o.pair(i, cols[k]) == want).collect()).collect()
        };
        let pairs = SoftmaxCrossEntropy::sets(of(Pair::Positive)).excluding(of(Pair::LeftOut));
        let g = MultiSimilarity::paper(pairs, true).geom("t", &[rows.len(), cols.len()]).unwrap();
        let want = crate::cpu::direct_contrastive::multi_similarity(&cos, &g, 1.0).0;
        assert!(want > 1e-3, "nothing mined: {want}");
        assert!((got - want).abs() <= 1e-5 + 1e-4 * want, "loss {got} against {want} in f64");
    }

    #[test]
    fn pairs_follow_the_window_and_the_gap_and_bad_settings_are_refused() {
        let o = PlaceOptions { weight: 1.0, window: 2, gap: 5, ..PlaceOptions::OFF };
        let kinds: Vec<Pair> = (0..7).map(|j| o.pair(10, 10 + j)).collect();
        use Pair::*;
        assert_eq!(kinds, [Positive, Positive, Positive, LeftOut, LeftOut, Negative, Negative]);
        assert_eq!(o.pair(10, 8), Positive);
        assert_eq!(o.pair(10, 6), LeftOut);
        o.check().unwrap();
        let near = o.neighbours(&[0, 4, 9, 9], 10, 1, 7);
        for (&i, &j) in [0usize, 4, 9, 9].iter().zip(&near) {
            assert!((1..=2).contains(&i.abs_diff(j)) && j < 10, "{i} → {j}");
        }
        assert_eq!(near, o.neighbours(&[0, 4, 9, 9], 10, 1, 7), "a pure function of seed and step");
        for bad in [
            PlaceOptions { window: 0, ..o },
            PlaceOptions { gap: 2, ..o },
            PlaceOptions { temperature: 0.0, ..o },
            PlaceOptions { temperature: f32::NAN, ..o },
            PlaceOptions { weight: 0.0, only: true, ..o },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}
