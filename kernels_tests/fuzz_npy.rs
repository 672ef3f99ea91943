//! A fuzz test of the numpy ground-truth reader (`--ground-truth FILE.npy`): from one fixed
//! seed, mutations of the valid fixtures of data/ground_truth/ — their headers (shapes,
//! dtypes, layout, the header's own length and magic), truncations at every length, and
//! byte flips in the data. Each mutant must load equal to the original or be refused with
//! a file error naming it; never a panic. The few mutants that are valid files saying
//! something else (a boolean matrix read as bytes, a matrix's layout flipped) must load
//! what they say, decoded here from their bytes.

use loopgan::data::{load_folder, LoadOptions};
use loopgan::place::ground_truth::{GroundTruth, Source};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

const SEED: u64 = 0x6e70_795f_6775;

/// Byte flips per fixture.
const FLIPS: usize = 120;

/// The fixtures that load on the layout of data/ground_truth/make_ground_truth.py.
const FIXTURES: [&str; 8] = [
    "vpr_bench.npy",
    "vpr_bench_numpy_items.npy",
    "vpr_bench_protocol2.npy",
    "vpr_bench_shared_rows.npy",
    "vpr_bench_no_match.npy",
    "index_matrix.npy",
    "bool_matrix.npy",
    "bool_matrix_fortran.npy",
];

/// That layout with 4×2 frames: query/ holds frames 5, 7, …, 35 and ref/ frames 1..40.
struct Layout {
    query: PathBuf,
    reference: PathBuf,
    query_names: Vec<String>,
    reference_names: Vec<String>,
}

impl Layout {
    fn new(dir: &Path) -> Layout {
        let name = |k: usize| format!("images-{k:05}.png");
        let (query, reference) = (dir.join("query"), dir.join("ref"));
        for (d, ks) in [(&query, (5..=35).step_by(2).collect::<Vec<_>>()), (&reference, (1..=40).collect())] {
            std::fs::create_dir_all(d).unwrap();
            for k in ks {
                image::GrayImage::from_pixel(4, 2, image::Luma([k as u8])).save(d.join(name(k))).unwrap();
            }
        }
        let names = |d: &Path| load_folder(d, &LoadOptions::default()).unwrap().names;
        Layout { query_names: names(&query), reference_names: names(&reference), query, reference }
    }

    fn load(&self, file: &Path) -> loopgan::Result<GroundTruth> {
        let src = Source::Npy(file.to_path_buf());
        GroundTruth::load(&src, &self.query, &self.query_names, &self.reference, &self.reference_names)
    }
}

/// What a mutant must do.
#[derive(Debug, PartialEq)]
enum Want {
    /// Load equal to the original, or be refused.
    SameOrRefused,
    /// Load these sets (a valid file saying something else).
    Sets(Vec<Vec<usize>>),
}

#[derive(Default)]
struct Tally {
    run: usize,
    same: usize,
    refused: usize,
    failures: Vec<String>,
}

impl Tally {
    /// Loads `bytes` as `file` in `dir` and checks the outcome against `want`.
    fn case(&mut self, layout: &Layout, dir: &Path, case: &str, original: &GroundTruth, bytes: &[u8], want: Want) {
        self.run += 1;
        let path = dir.join("mutant.npy");
        std::fs::write(&path, bytes).unwrap();
        let got = match catch_unwind(AssertUnwindSafe(|| layout.load(&path))) {
            Ok(g) => g,
            Err(_) => return self.failures.push(format!("{case}: panicked")),
        };
        match (got, want) {
            (Ok(g), Want::SameOrRefused) if &g == original => self.same += 1,
            (Ok(g), Want::SameOrRefused) => self.failures.push(format!("{case}: loaded other sets {:?}", sets(&g))),
            (Ok(g), Want::Sets(s)) if sets(&g) == s => self.same += 1,
            (Ok(g), Want::Sets(s)) => self.failures.push(format!("{case}: loaded {:?}, not {s:?}", sets(&g))),
            (Err(e), Want::SameOrRefused) => {
                if e.to_string().contains("mutant.npy") {
                    self.refused += 1;
                } else {
                    self.failures.push(format!("{case}: the error does not name the file: {e}"));
                }
            }
            (Err(e), Want::Sets(_)) => self.failures.push(format!("{case}: refused a valid file: {e}")),
        }
    }
}

fn sets(g: &GroundTruth) -> Vec<Vec<usize>> {
    (0..g.queries()).map(|q| g.references_of(q).to_vec()).collect()
}

/// The header dict of an .npy file: (its byte range, its text).
fn header(bytes: &[u8]) -> (std::ops::Range<usize>, String) {
    let (start, len) = match bytes[6] {
        1 => (10, u16::from_le_bytes([bytes[8], bytes[9]]) as usize),
        _ => (12, u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize),
    };
    (start..start + len, String::from_utf8(bytes[start..start + len].to_vec()).unwrap())
}

/// `bytes` with header text `text` (padded with spaces, or grown, to keep a version-1 file
/// valid: magic, length, dict, newline).
fn with_header(bytes: &[u8], text: &str) -> Vec<u8> {
    let (range, _) = header(bytes);
    let dict = text.trim_end();
    let total = (10 + dict.len() + 1).div_ceil(64) * 64;
    let mut h = dict.to_string();
    while 10 + h.len() + 1 < total {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(&bytes[range.end..]);
    out
}

/// The sets of the data of a matrix fixture (`[16, 40]` booleans or `[16, 4]` int32 indices
/// padded with -1) read in C or Fortran order, decoded here from the bytes.
fn reread(fixture: &str, data: &[u8], fortran: bool) -> Vec<Vec<usize>> {
    let (values, k): (Vec<i64>, usize) = if fixture.starts_with("bool") {
        (data.iter().map(|&b| i64::from(b)).collect(), 40)
    } else {
        (data.chunks_exact(4).map(|c| i64::from(i32::from_le_bytes(c.try_into().unwrap()))).collect(), 4)
    };
    let at = |q: usize, j: usize| values[if fortran { j * 16 + q } else { q * k + j }];
    (0..16)
        .map(|q| {
            let mut s: Vec<usize> = if k == 40 {
                (0..k).filter(|&j| at(q, j) == 1).collect()
            } else {
                (0..k).map(|j| at(q, j)).filter(|&v| v >= 0).map(|v| v as usize).collect()
            };
            s.sort_unstable();
            s.dedup();
            s
        })
        .collect()
}

/// The header mutations: (name, new header text).
fn header_mutations(text: &str) -> Vec<(String, String)> {
    let shape_start = text.find("'shape': (").unwrap() + "'shape': ".len();
    let shape_end = shape_start + text[shape_start..].find(')').unwrap() + 1;
    let descr_start = text.find("'descr': '").unwrap() + "'descr': ".len();
    let descr_end = descr_start + 1 + text[descr_start + 1..].find('\'').unwrap() + 1;
    let mut out = Vec::new();
    for shape in [
        "(4611686018427387904, 4)",
        "(9223372036854775808, 2)",
        "(18446744073709551615, 18446744073709551615)",
        "(16, 4611686018427387904)",
        "(0, 2)",
        "(0, 0)",
        "(16,)",
        "()",
        "(16, 2, 2)",
        "(17, 2)",
        "(15, 4)",
        "(32, 2)",
        "(8, 80)",
        "(40, 16)",
        "(16, 41)",
        "(-1, 2)",
        "(16, x)",
    ] {
        out.push((format!("shape {shape}"), format!("{}{shape}{}", &text[..shape_start], &text[shape_end..])));
    }
    for descr in
        ["'<i8'", "'|O'", "'<f4'", "'>i4'", "'|b1'", "'<u8'", "'<i2'", "'|u1'", "'|i1'", "'<c16'", "'|V4'", "'zz'"]
    {
        out.push((format!("descr {descr}"), format!("{}{descr}{}", &text[..descr_start], &text[descr_end..])));
    }
    for (from, to) in [("False", "True"), ("True", "False")] {
        if text.contains(from) {
            out.push((format!("fortran_order {to}"), text.replacen(from, to, 1)));
        }
    }
    out.push(("no closing brace".into(), text.replace('}', "")));
    out.push(("empty dict".into(), "{}".into()));
    out
}

#[test]
fn mutated_numpy_ground_truth_loads_equal_or_is_refused_never_panics() {
    let tmp = tempfile::tempdir().unwrap();
    let layout = Layout::new(tmp.path());
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let mut tally = Tally::default();
    let mut per_fixture = Vec::new();
    for fixture in FIXTURES {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ground_truth").join(fixture);
        let bytes = std::fs::read(&file).unwrap();
        let original = layout.load(&file).unwrap_or_else(|e| panic!("{fixture} must load: {e}"));
        let before = tally.run;
        let (range, text) = header(&bytes);
        // the header rewritten as it is must load equal (the rewriting is sound)
        tally.case(
            &layout,
            tmp.path(),
            &format!("{fixture} as is"),
            &original,
            &with_header(&bytes, &text),
            Want::Sets(sets(&original)),
        );
        for (what, h) in header_mutations(&text) {
            // a boolean matrix read as bytes is a valid [16, 40] index matrix of 0s and 1s:
            // every query's references are {0, 1} (each row has a false and a true)
            let matrix = fixture.starts_with("bool") || fixture == "index_matrix.npy";
            let want = if fixture.starts_with("bool") && (what == "descr '|u1'" || what == "descr '|i1'") {
                Want::Sets(vec![vec![0, 1]; 16])
            } else if matrix && what.starts_with("fortran_order") {
                // a matrix's values read in the other order: what that order says
                Want::Sets(reread(fixture, &bytes[range.end..], what.ends_with("True")))
            } else {
                Want::SameOrRefused
            };
            tally.case(&layout, tmp.path(), &format!("{fixture} {what}"), &original, &with_header(&bytes, &h), want);
        }
        // the header's length, magic and version damaged
        for (what, at, value) in
            [("magic", 1, b'X'), ("version", 6, 9), ("length low", 8, 0xff), ("length high", 9, 0xff)]
        {
            let mut m = bytes.clone();
            m[at] = value;
            tally.case(&layout, tmp.path(), &format!("{fixture} {what}"), &original, &m, Want::SameOrRefused);
        }
        // truncated: in the header, at its end, and through the data
        let mut cuts: Vec<usize> = vec![0, 5, 9, range.start + 3, range.end - 1, range.end];
        cuts.extend((range.end + 1..bytes.len()).step_by(((bytes.len() - range.end) / 40).max(1)));
        cuts.push(bytes.len() - 1);
        for cut in cuts {
            tally.case(
                &layout,
                tmp.path(),
                &format!("{fixture} cut at {cut}"),
                &original,
                &bytes[..cut],
                Want::SameOrRefused,
            );
        }
        // bytes after the data: a matrix's size no longer matches; a pickle ends at its STOP
        let mut longer = bytes.clone();
        longer.extend_from_slice(&[0u8; 8]);
        tally.case(
            &layout,
            tmp.path(),
            &format!("{fixture} 8 bytes appended"),
            &original,
            &longer,
            Want::SameOrRefused,
        );
        // a byte of the data inverted (an index matrix's values would be valid other indices,
        // so it takes its header mutations and cuts alone)
        if fixture != "index_matrix.npy" {
            for _ in 0..FLIPS {
                let at = rng.gen_range(range.end..bytes.len());
                let mut m = bytes.clone();
                m[at] ^= 0xff;
                tally.case(
                    &layout,
                    tmp.path(),
                    &format!("{fixture} byte {at} inverted"),
                    &original,
                    &m,
                    Want::SameOrRefused,
                );
            }
        }
        per_fixture.push((fixture, tally.run - before));
    }
    // an object array with no rows given absurd row counts: refused, never read past its items
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ground_truth/empty_objects.npy");
    let bytes = std::fs::read(&file).unwrap();
    let (_, text) = header(&bytes);
    let none = GroundTruth::from_sets(Vec::new());
    let before = tally.run;
    for (what, h) in header_mutations(&text) {
        tally.case(
            &layout,
            tmp.path(),
            &format!("empty_objects.npy {what}"),
            &none,
            &with_header(&bytes, &h),
            Want::SameOrRefused,
        );
    }
    per_fixture.push(("empty_objects.npy", tally.run - before));
    eprintln!(
        "{} cases: {} loaded as they should, {} refused; per fixture {per_fixture:?}",
        tally.run, tally.same, tally.refused
    );
    assert!(
        tally.failures.is_empty(),
        "{} of {} cases wrong:\n{}",
        tally.failures.len(),
        tally.run,
        tally.failures.join("\n")
    );
    assert!(per_fixture.iter().all(|&(_, n)| n >= 25), "every fixture ran its cases: {per_fixture:?}");
    assert!(tally.run >= 1500, "{} cases run", tally.run);
    assert!(tally.refused >= tally.run / 2, "most mutants are refused: {} of {}", tally.refused, tally.run);
}
