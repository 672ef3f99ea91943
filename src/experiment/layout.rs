//! What `loopgan experiment --data DIR` finds in DIR: a frame-aligned route (`summer/` and
//! `winter/`, the Nordland layout) or a VPR dataset (`ref/` and `query/` of any lengths, the
//! VPR-Bench layout) with its ground truth: the flags', else VPR-Bench's
//! `ground_truth_new.npy` beside the folders.

use crate::error::{Error, Result};
use crate::place::ground_truth::Source;
use std::path::{Path, PathBuf};

/// The ground-truth file VPR-Bench ships beside `ref/` and `query/`.
pub const VPR_BENCH_TRUTH: &str = "ground_truth_new.npy";

/// The two layouts.
#[derive(Clone, Debug, PartialEq)]
pub enum Layout {
    /// Summer references and winter queries, query i the place of reference i.
    Aligned { summer: PathBuf, winter: PathBuf },
    /// A map (`ref/`) and queries (`query/`) with their correct references.
    Vpr { reference: PathBuf, query: PathBuf, truth: Source },
}

impl Layout {
    /// The layout of `data`; `truth`: the ground truth the flags name, which only a VPR
    /// dataset takes.
    pub fn of_folder(data: &Path, truth: Option<Source>) -> Result<Layout> {
        let has = |name: &str| data.join(name).is_dir();
        if has("summer") && has("winter") {
            if let Some(t) = truth {
                return Err(Error::Invalid(format!(
                    "{} is a frame-aligned route (summer/ and winter/), correct within ±--tolerance frames, but \
                     {} is given; drop it, or lay the frames out as ref/ and query/",
                    data.display(),
                    t.describe()
                )));
            }
            return Ok(Layout::Aligned { summer: data.join("summer"), winter: data.join("winter") });
        }
        if has("ref") && has("query") {
            let truth = match truth {
                Some(t) => t,
                None if data.join(VPR_BENCH_TRUTH).is_file() => Source::Npy(data.join(VPR_BENCH_TRUTH)),
                None => {
                    return Err(Error::Invalid(format!(
                        "{} holds ref/ and query/ but no {VPR_BENCH_TRUTH}; give the ground truth with \
                         --ground-truth FILE (CSV or .npy) or --positions-query, --positions-reference and --radius",
                        data.display()
                    )))
                }
            };
            return Ok(Layout::Vpr { reference: data.join("ref"), query: data.join("query"), truth });
        }
        Err(Error::Invalid(format!(
            "{} holds neither summer/ and winter/ (a frame-aligned route) nor ref/ and query/ (a VPR dataset \
             with a ground truth); lay the frames out as one of the two",
            data.display()
        )))
    }

    /// (the reference folder, the query folder): `train`'s A and B.
    pub fn folders(&self) -> (&Path, &Path) {
        match self {
            Layout::Aligned { summer, winter } => (summer, winter),
            Layout::Vpr { reference, query, .. } => (reference, query),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_layout_is_found_and_a_folder_of_neither_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let e = Layout::of_folder(d, None).unwrap_err().to_string();
        assert!(e.contains("neither summer/ and winter/") && e.contains("ref/ and query/"), "{e}");
        std::fs::create_dir_all(d.join("ref")).unwrap();
        std::fs::create_dir_all(d.join("query")).unwrap();
        let e = Layout::of_folder(d, None).unwrap_err().to_string();
        assert!(e.contains("no ground_truth_new.npy") && e.contains("--ground-truth"), "{e}");
        let csv = Source::Csv(d.join("gt.csv"));
        assert_eq!(
            Layout::of_folder(d, Some(csv.clone())).unwrap(),
            Layout::Vpr { reference: d.join("ref"), query: d.join("query"), truth: csv.clone() }
        );
        std::fs::write(d.join(VPR_BENCH_TRUTH), b"").unwrap();
        let found = Layout::of_folder(d, None).unwrap();
        assert_eq!(found.folders(), (d.join("ref").as_path(), d.join("query").as_path()));
        assert!(matches!(found, Layout::Vpr { truth: Source::Npy(p), .. } if p == d.join(VPR_BENCH_TRUTH)));
        std::fs::create_dir_all(d.join("summer")).unwrap();
        std::fs::create_dir_all(d.join("winter")).unwrap();
        assert!(matches!(Layout::of_folder(d, None).unwrap(), Layout::Aligned { .. }));
        let e = Layout::of_folder(d, Some(csv)).unwrap_err().to_string();
        assert!(e.contains("frame-aligned route") && e.contains("gt.csv") && e.contains("drop it"), "{e}");
    }
}
