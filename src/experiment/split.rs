//! The paper's split (its §IV): test on one part of a frame-aligned route, train
//! on disjoint parts — summer from one, winter from another — so no true pair is ever
//! seen in training; and a validation part, disjoint from the test, that chooses the
//! checkpoint.
//!
//! A VPR dataset (`ref/` and `query/` of different lengths, with a ground truth) splits its
//! query folder the same way — test, validation, training — and the reference folder is the
//! map: the references train the GANs (`train_a`, by default all of them), and the test and
//! validation queries are matched against all of them. No test or validation query is
//! trained on.

use crate::data::FrameRange;
use crate::error::{Error, Result};

/// The four parts of a route of frame-aligned summer/winter folders (1-based positions):
/// test, validation and one training part per season.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Split {
    /// Frames evaluated (queries and references).
    pub test: FrameRange,
    /// Summer frames trained on.
    pub train_a: FrameRange,
    /// Winter frames trained on.
    pub train_b: FrameRange,
    /// Frame pairs the checkpoint is chosen on (`--val`): disjoint from the test, and by
    /// default from both training parts too.
    pub val: FrameRange,
}

/// The default validation part's least length: validation needs 12 pairs after the motion
/// filter (SeqSLAM's ds 10 window), and the filter drops a few.
pub const MIN_VAL: usize = 16;

/// The shortest route [`Split::default_for`] splits: a quarter for the test, [`MIN_VAL`]
/// validation frames and two training parts as long as the test.
pub const MIN_FRAMES: usize = 64;

fn overlaps(x: FrameRange, y: FrameRange) -> bool {
    x.first <= y.last && y.first <= x.last
}

impl Split {
    /// The default split of a route of `frames` frames: the first quarter is the test (the
    /// proportion of `../shared/data/nordland_trimmed/README.md`), the next tenth the
    /// validation pairs, and the rest is halved: summer trains on the first half, winter on
    /// the second (2400 frames: test 1:600, validation 601:840, summer 841:1620, winter
    /// 1621:2400). No frame of the validation pairs is trained on, in either season. The
    /// validation part has at least [`MIN_VAL`] frames.
    pub fn default_for(frames: usize) -> Result<Split> {
        if frames < MIN_FRAMES {
            return Err(Error::Invalid(format!(
                "a route of {frames} frames is too short to split into test, validation and two training parts; \
                 the default split needs at least {MIN_FRAMES} frames (or give --test, --val, --train-a and --train-b)"
            )));
        }
        let test_last = frames / 4;
        let val_last = test_last + (frames / 10).max(MIN_VAL);
        let a_last = val_last + (frames - val_last) / 2;
        Ok(Split {
            test: FrameRange { first: 1, last: test_last },
            val: FrameRange { first: test_last + 1, last: val_last },
            train_a: FrameRange { first: val_last + 1, last: a_last },
            train_b: FrameRange { first: a_last + 1, last: frames },
        })
    }

    /// Checks that every part lies within `frames` and that the parts are pairwise disjoint.
    pub fn validate(&self, frames: usize) -> Result<()> {
        for (name, r) in
            [("--test", self.test), ("--train-a", self.train_a), ("--train-b", self.train_b), ("--val", self.val)]
        {
            if r.last > frames {
                return Err(Error::Invalid(format!(
                    "{name} {} reaches past the route's {frames} frames; choose frames within 1:{frames}",
                    r
                )));
            }
        }
        let pairs = [
            ("--test", self.test, "--train-a", self.train_a),
            ("--test", self.test, "--train-b", self.train_b),
            ("--train-a", self.train_a, "--train-b", self.train_b),
        ];
        for (n1, r1, n2, r2) in pairs {
            if overlaps(r1, r2) {
                return Err(Error::Invalid(format!(
                    "{n1} {} and {n2} {} overlap; the paper's protocol needs disjoint parts \
                     (no true summer/winter pair may be seen in training)",
                    r1, r2
                )));
            }
        }
        if overlaps(self.val, self.test) {
            return Err(Error::Invalid(format!(
                "--val {} and --test {} overlap; the checkpoint must be chosen on frames the test never sees",
                self.val, self.test
            )));
        }
        Ok(())
    }

    /// The default split of a VPR dataset of `queries` query and `references` reference frames:
    /// the query folder split as [`Split::default_for`] splits a route (test, validation, then
    /// the rest trained on as `train_b`) and every reference trained on as `train_a`.
    pub fn default_unaligned(queries: usize, references: usize) -> Result<Split> {
        if queries < MIN_FRAMES || references == 0 {
            return Err(Error::Invalid(format!(
                "{queries} query and {references} reference frames are too few to split into test, validation and \
                 training queries; the default split needs at least {MIN_FRAMES} queries and one reference (or give \
                 --test, --val, --train-a and --train-b)"
            )));
        }
        let d = Split::default_for(queries)?;
        Ok(Split {
            test: d.test,
            val: d.val,
            train_a: FrameRange { first: 1, last: references },
            train_b: FrameRange { first: d.val.last + 1, last: queries },
        })
    }

    /// [`Split::validate`] for a VPR dataset: `train_a` within the `references`; the test,
    /// validation and `train_b` within the `queries`; no test or validation query trained on,
    /// no test query validated on.
    pub fn validate_unaligned(&self, queries: usize, references: usize) -> Result<()> {
        if self.train_a.last > references {
            return Err(Error::Invalid(format!(
                "--train-a {} reaches past the {references} reference frames; choose frames within 1:{references}",
                self.train_a
            )));
        }
        for (name, r) in [("--test", self.test), ("--train-b", self.train_b), ("--val", self.val)] {
            if r.last > queries {
                return Err(Error::Invalid(format!(
                    "{name} {r} reaches past the {queries} query frames; choose query frames within 1:{queries}"
                )));
            }
        }
        for (n1, r1, n2, r2, why) in [
            ("--test", self.test, "--train-b", self.train_b, "no test query may be trained on"),
            ("--val", self.val, "--test", self.test, "the checkpoint must be chosen on queries the test never sees"),
            ("--val", self.val, "--train-b", self.train_b, "no validation query may be trained on"),
        ] {
            if overlaps(r1, r2) {
                return Err(Error::Invalid(format!("{n1} {r1} and {n2} {r2} overlap; {why}")));
            }
        }
        Ok(())
    }

    /// `test queries 1:50, validation queries 51:70; training: references 1:200, queries 71:200`.
    pub fn describe_unaligned(&self) -> String {
        format!(
            "test queries {}, validation queries {}; training: references {}, queries {}",
            self.test, self.val, self.train_a, self.train_b
        )
    }

    /// `test 1:600, summer 841:1620, winter 1621:2400, validation 601:840`.
    pub fn describe(&self) -> String {
        format!("test {}, summer {}, winter {}, validation {}", self.test, self.train_a, self.train_b, self.val)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_matches_the_nordland_readme() {
        let s = Split::default_for(2400).unwrap();
        assert_eq!(s.describe(), "test 1:600, summer 841:1620, winter 1621:2400, validation 601:840");
        s.validate(2400).unwrap();
        let odd = Split::default_for(1001).unwrap();
        odd.validate(1001).unwrap();
        assert_eq!(odd.train_b.last, 1001);
        assert_eq!(odd.val.first, odd.test.last + 1);
        assert_eq!(odd.train_a.first, odd.val.last + 1);
        assert!(Split::default_for(MIN_FRAMES - 1).unwrap_err().to_string().contains("at least 64 frames"));
        // a short route still gets a validation part long enough to validate on
        let short = Split::default_for(MIN_FRAMES).unwrap();
        short.validate(MIN_FRAMES).unwrap();
        assert_eq!(short.val.last - short.val.first + 1, MIN_VAL);
        assert!(short.train_a.last >= short.train_a.first && short.train_b.last == MIN_FRAMES);
    }

    #[test]
    fn a_vpr_dataset_splits_its_queries_and_trains_on_every_reference() {
        let s = Split::default_unaligned(200, 350).unwrap();
        assert_eq!(
            s.describe_unaligned(),
            "test queries 1:50, validation queries 51:70; training: references 1:350, queries 71:200"
        );
        s.validate_unaligned(200, 350).unwrap();
        // the query folder splits as a route of that many frames would
        let d = Split::default_for(200).unwrap();
        assert_eq!((s.test, s.val), (d.test, d.val));
        assert!(Split::default_unaligned(MIN_FRAMES - 1, 500).unwrap_err().to_string().contains("at least 64 queries"));
        let r = |first, last| FrameRange { first, last };
        let e = Split { train_a: r(1, 351), ..s }.validate_unaligned(200, 350).unwrap_err().to_string();
        assert!(e.contains("--train-a 1:351 reaches past the 350 reference frames"), "{e}");
        let e = Split { train_b: r(40, 200), ..s }.validate_unaligned(200, 350).unwrap_err().to_string();
        assert!(e.contains("--test 1:50 and --train-b 40:200 overlap"), "{e}");
        let e = Split { val: r(50, 60), ..s }.validate_unaligned(200, 350).unwrap_err().to_string();
        assert!(e.contains("--val 50:60 and --test 1:50 overlap"), "{e}");
        let e = Split { val: r(60, 80), ..s }.validate_unaligned(200, 350).unwrap_err().to_string();
        assert!(e.contains("--val 60:80 and --train-b 71:200 overlap"), "{e}");
        let e = s.validate_unaligned(199, 350).unwrap_err().to_string();
        assert!(e.contains("past the 199 query frames"), "{e}");
    }

    #[test]
    fn overlapping_or_out_of_range_parts_are_refused() {
        let r = |first, last| FrameRange { first, last };
        let v = r(11, 14);
        let s = Split { test: r(1, 10), train_a: r(10, 20), train_b: r(21, 30), val: v };
        let e = s.validate(30).unwrap_err().to_string();
        assert!(e.contains("--test 1:10 and --train-a 10:20 overlap"), "{e}");
        let s = Split { test: r(1, 10), train_a: r(11, 20), train_b: r(15, 30), val: v };
        assert!(s.validate(30).unwrap_err().to_string().contains("--train-a 11:20 and --train-b 15:30"));
        let s = Split { test: r(1, 10), train_a: r(11, 20), train_b: r(21, 31), val: v };
        assert!(s.validate(30).unwrap_err().to_string().contains("reaches past the route's 30 frames"));
        let s = Split { test: r(1, 10), train_a: r(11, 20), train_b: r(21, 30), val: r(5, 12) };
        let e = s.validate(30).unwrap_err().to_string();
        assert!(e.contains("--val 5:12 and --test 1:10 overlap"), "{e}");
        // validation may overlap a training part: its pairs are never trained on as pairs
        Split { val: r(21, 24), ..s }.validate(30).unwrap();
    }
}
