//! Folders that are not frame-aligned (`--ground-truth`, `--positions-query`/`--positions-reference`/
//! `--radius`): a VPR-Bench-style fixture from the synthetic route, the metrics against the
//! ground-truth sets, the refusals of bad files, and the unchanged frame-aligned default.

mod common;

use common::{assert_refused, loopgan, text};
use loopgan::place::ground_truth::GroundTruth;
use loopgan::place::metrics::{evaluate, QueryMatch};
use std::path::{Path, PathBuf};

/// Frame k (1-based) of the synthetic route.
fn name(k: usize) -> String {
    format!("images-{k:05}.png")
}

/// A synthetic route of 40 frames in `dir`/summer and `dir`/winter, and a VPR-Bench-style
/// layout of it: `dir`/ref = summer frames 1..40, `dir`/query = winter frames 5, 7, …, 35.
struct Fixture {
    dir: PathBuf,
    summer: String,
    winter: String,
    reference: String,
    query: String,
    /// Query frame numbers, in order.
    queries: Vec<usize>,
}

fn fixture(dir: &Path) -> Fixture {
    let o = loopgan(&["synth", "--out", dir.to_str().unwrap(), "--frames", "40"]);
    assert!(o.status.success(), "{}", text(&o));
    let s = |n: &str| dir.join(n).to_str().unwrap().to_string();
    std::fs::create_dir_all(dir.join("ref")).unwrap();
    std::fs::create_dir_all(dir.join("query")).unwrap();
    for k in 1..=40 {
        std::fs::copy(dir.join("summer").join(name(k)), dir.join("ref").join(name(k))).unwrap();
    }
    let queries: Vec<usize> = (5..=35).step_by(2).collect();
    for &k in &queries {
        std::fs::copy(dir.join("winter").join(name(k)), dir.join("query").join(name(k))).unwrap();
    }
    Fixture {
        dir: dir.to_path_buf(),
        summer: s("summer"),
        winter: s("winter"),
        reference: s("ref"),
        query: s("query"),
        queries,
    }
}

fn write(path: &Path, text: &str) -> String {
    std::fs::write(path, text).unwrap();
    path.to_str().unwrap().to_string()
}

impl Fixture {
    /// The CSV `query,references…` with frames k−1, k, k+1 correct for query frame k.
    fn csv(&self) -> String {
        let mut t = String::from("query,references\n");
        for &k in &self.queries {
            t += &format!("{},{},{},{}\n", name(k), name(k - 1), name(k), name(k + 1));
        }
        write(&self.dir.join("gt.csv"), &t)
    }

    /// Positions: frame k at (10·k, 0) in both folders.
    fn positions(&self) -> (String, String) {
        let q: String = self.queries.iter().map(|&k| format!("{},{},0\n", name(k), 10 * k)).collect();
        let r: String = (1..=40).map(|k| format!("{},{},0\n", name(k), 10 * k)).collect();
        (
            write(&self.dir.join("pos_q.csv"), &format!("file,x,y\n{q}")),
            write(&self.dir.join("pos_r.csv"), &format!("file,x,y\n{r}")),
        )
    }

    /// `loopgan seqslam` on the VPR layout with `extra`; the output folder.
    fn seqslam(&self, out: &str, extra: &[&str]) -> std::process::Output {
        let out = self.dir.join(out);
        let args = [
            &["seqslam", "--query", &self.query, "--reference", &self.reference][..],
            &["--out", out.to_str().unwrap(), "--seq", "1,3", "--ds", "4", "--backend", "cpu"],
            extra,
        ]
        .concat();
        loopgan(&args)
    }
}

fn report(dir: &Path, out: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(out).join("report.json")).unwrap()).unwrap()
}

/// R@1 of `method` at `seq` in a report.
fn r1(rep: &serde_json::Value, method: &str, seq: u64) -> f64 {
    rep["results"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["method"] == method && r["seq"] == seq)
        .unwrap_or_else(|| panic!("no {method} seq {seq} in {rep}"))["recall_at_1"]
        .as_f64()
        .unwrap()
}

#[test]
fn a_csv_and_positions_encoding_the_same_sets_give_the_same_sensible_report() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let gt = f.csv();
    let (pq, pr) = f.positions();
    let o = f.seqslam("csv", &["--ground-truth", &gt]);
    assert!(o.status.success(), "{}", text(&o));
    let o = f.seqslam("pos", &["--positions-query", &pq, "--positions-reference", &pr, "--radius", "10"]);
    assert!(o.status.success(), "{}", text(&o));
    let (a, b) = (report(tmp.path(), "csv"), report(tmp.path(), "pos"));
    assert_eq!(a["queries"], 16);
    assert_eq!(a["references"], 40);
    assert_eq!(a["results"], b["results"], "the two fixtures encode the same sets");
    assert!(r1(&a, "patchnorm-std", 1) > 0.0, "{a}");
    assert!(r1(&a, "seqslam-raw", 4) > 0.0, "{a}");
    let md = std::fs::read_to_string(tmp.path().join("csv").join("report.md")).unwrap();
    assert!(md.contains("motion filter off"), "{md}");
    assert!(md.contains("gt.csv"), "{md}");
}

#[test]
fn indices_name_the_same_frames_as_file_names() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let by_name = f.csv();
    // query frame k is index (k − 5) / 2 of query/, reference frame k is index k − 1 of ref/
    let t: String = f.queries.iter().enumerate().map(|(i, &k)| format!("{i},{},{},{}\n", k - 2, k - 1, k)).collect();
    let by_index = write(&tmp.path().join("gt_idx.csv"), &t);
    assert!(f.seqslam("n", &["--ground-truth", &by_name]).status.success());
    let o = f.seqslam("i", &["--ground-truth", &by_index]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(report(tmp.path(), "n")["results"], report(tmp.path(), "i")["results"]);
}

#[test]
fn a_ground_truth_of_the_tolerance_rule_matches_the_frame_aligned_default() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let common = |out: &str| {
        let out = tmp.path().join(out);
        vec![
            "seqslam".to_string(),
            "--query".into(),
            f.winter.clone(),
            "--reference".into(),
            f.summer.clone(),
            "--out".into(),
            out.to_str().unwrap().into(),
            "--seq".into(),
            "1,3".into(),
            "--ds".into(),
            "4".into(),
            "--backend".into(),
            "cpu".into(),
        ]
    };
    let args = common("aligned");
    let o = loopgan(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o));
    let aligned = report(tmp.path(), "aligned");
    // the synthetic route moves every frame: the motion filter keeps all 40, so ±1 on the
    // kept frames is ±1 on the files
    assert_eq!(aligned["queries"], 40, "{aligned}");
    let t: String = (1..=40)
        .map(|k| {
            let refs: Vec<String> = (k.max(2) - 1..=(k + 1).min(40)).map(name).collect();
            format!("{},{}\n", name(k), refs.join(","))
        })
        .collect();
    let gt = write(&tmp.path().join("tol.csv"), &t);
    let mut args = common("gt");
    args.extend(["--ground-truth".to_string(), gt]);
    let o = loopgan(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", text(&o));
    let with_gt = report(tmp.path(), "gt");
    assert_eq!(aligned["results"], with_gt["results"]);
    assert_eq!(aligned["queries"], with_gt["queries"]);
    let md = std::fs::read_to_string(tmp.path().join("aligned").join("report.md")).unwrap();
    assert!(md.contains("40 of 40 frame pairs kept by the motion filter"), "{md}");
}

#[test]
fn queries_without_a_correct_reference_are_false_positives_outside_recall() {
    let m = |c: usize, conf: f64| Some(QueryMatch { candidates: vec![c], confidence: conf });
    // query 0: correct {0}; query 1: none (its match is a false positive); query 2: correct {2}
    let g = GroundTruth::from_sets(vec![vec![0], vec![], vec![2]]);
    assert!(g.correct(0, 0) && !g.correct(1, 1) && !g.correct(2, 0));
    assert_eq!(g.matchable(), 2);
    let r = evaluate(&[m(0, 0.9), m(1, 0.8), m(2, 0.7)], &g);
    assert_eq!(r.recall_at_1, 1.0, "recall counts only the two matchable queries");
    let last = r.pr.last().unwrap();
    assert_eq!((last.recall, last.precision), (1.0, 2.0 / 3.0));
    assert_eq!(r.recall_at_100_precision, 0.5);
    // the same matches under ±0 on three aligned queries: all three correct
    assert_eq!(evaluate(&[m(0, 0.9), m(1, 0.8), m(2, 0.7)], 0).recall_at_1, 1.0);
}

#[test]
fn bad_ground_truth_files_are_refused_naming_the_file_the_line_and_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let d = tmp.path();
    let (pq, pr) = f.positions();
    let gt = f.csv();
    let refuse = |extra: &[&str], want: &[&str]| assert_refused(&f.seqslam("bad", extra), want);

    let unknown = write(&d.join("unknown.csv"), &format!("{},nope.png\n", name(5)));
    refuse(&["--ground-truth", &unknown], &["unknown.csv", "line 1", "nope.png", "file name"]);
    let range = write(&d.join("range.csv"), &format!("{},40\n", name(5)));
    refuse(&["--ground-truth", &range], &["range.csv", "line 1", "index 40 is out of range", "below 40"]);
    let twice = write(&d.join("twice.csv"), &format!("{0},{0}\n{0},{1}\n", name(5), name(6)));
    refuse(&["--ground-truth", &twice], &["twice.csv", "line 2", "listed twice", "line 1"]);
    let missing = write(&d.join("missing.csv"), &format!("{},{}\n", name(5), name(5)));
    refuse(&["--ground-truth", &missing], &["missing.csv", &name(7), "has no line"]);

    let short = write(&d.join("short.csv"), &format!("{},50,0\n", name(5)));
    refuse(
        &["--positions-query", &short, "--positions-reference", &pr, "--radius", "10"],
        &["short.csv", &name(7), "has no position"],
    );
    let nan = write(&d.join("nan.csv"), &std::fs::read_to_string(&pq).unwrap().replace(",50,0", ",fifty,0"));
    refuse(
        &["--positions-query", &nan, "--positions-reference", &pr, "--radius", "10"],
        &["nan.csv", "line 2", "`fifty` is not a finite number"],
    );
    for bad in ["-1", "inf", "NaN"] {
        refuse(
            &["--positions-query", &pq, "--positions-reference", &pr, &format!("--radius={bad}")],
            &["--radius", "finite"],
        );
    }
    refuse(&["--radius", "10"], &["--positions-query", "--positions-reference"]);
    refuse(&["--ground-truth", &gt, "--positions-query", &pq], &["--ground-truth", "both given"]);
    // without a ground truth, folders of different lengths are still refused
    refuse(&[], &["frame-aligned folders must hold as many frames"]);
}

#[test]
fn eval_runs_every_method_on_the_vpr_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let gt = f.csv();
    let run = tmp.path().join("run");
    let tiny = ["--base-channels", "2", "--feature-dim", "4", "--batch", "4", "--backend", "cpu"];
    let o = loopgan(
        &[&["train", "--a", &f.summer, "--b", &f.winter, "--out", run.to_str().unwrap(), "--steps", "2"][..], &tiny]
            .concat(),
    );
    assert!(o.status.success(), "{}", text(&o));
    let ckpt = run.join("checkpoint.safetensors");
    let out = tmp.path().join("eval");
    let o = loopgan(&[
        "eval",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--query",
        &f.query,
        "--reference",
        &f.reference,
        "--ground-truth",
        &gt,
        "--out",
        out.to_str().unwrap(),
        "--seq",
        "1",
        "--ds",
        "4",
        "--methods",
        "all",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("correct as the ground truth lists"), "{}", text(&o));
    let rep = report(tmp.path(), "eval");
    assert_eq!((rep["queries"].as_u64(), rep["references"].as_u64()), (Some(16), Some(40)));
    // the baselines are those of `seqslam` on the same ground truth
    assert!(f.seqslam("base", &["--ground-truth", &gt]).status.success());
    let base = report(tmp.path(), "base");
    assert_eq!(r1(&rep, "patchnorm-std", 1), r1(&base, "patchnorm-std", 1));
    assert_eq!(r1(&rep, "seqslam-raw", 4), r1(&base, "seqslam-raw", 4));
    assert!(rep["results"].as_array().unwrap().iter().any(|r| r["method"] == "seqslam-fused-std"), "{rep}");
}

/// A numpy ground-truth fixture of data/ground_truth/ (made by its make_ground_truth.py for
/// this fixture's layout).
fn npy(file: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/ground_truth").join(file).to_str().unwrap().to_string()
}

#[test]
fn numpy_files_as_vpr_datasets_publish_them_give_the_csv_report() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let gt = f.csv();
    assert!(f.seqslam("csv", &["--ground-truth", &gt]).status.success());
    let want = report(tmp.path(), "csv");
    // VPR-Bench's object arrays (Python ints; numpy ints and arrays; pickle protocol 2),
    // an index matrix padded with -1, a boolean matrix in C and Fortran order
    for file in [
        "vpr_bench.npy",
        "vpr_bench_numpy_items.npy",
        "vpr_bench_protocol2.npy",
        "index_matrix.npy",
        "bool_matrix.npy",
        "bool_matrix_fortran.npy",
    ] {
        let o = f.seqslam(file, &["--ground-truth", &npy(file)]);
        assert!(o.status.success(), "{file}: {}", text(&o));
        let got = report(tmp.path(), file);
        assert_eq!(got["results"], want["results"], "{file} encodes the CSV's sets");
        assert_eq!(got["queries"], want["queries"], "{file}");
    }
}

#[test]
fn bad_numpy_ground_truth_files_are_refused_naming_the_problem_and_the_fix() {
    let tmp = tempfile::tempdir().unwrap();
    let f = fixture(tmp.path());
    let refuse = |gt: &str, want: &[&str]| assert_refused(&f.seqslam("bad", &["--ground-truth", gt]), want);
    refuse(&npy("bool_matrix_transposed.npy"), &["[40, 16]", "16 queries and 40 references", "m.T"]);
    refuse(&npy("pairs.npy"), &["pairs.npy", "first column counts the rows", "CSV"]);
    refuse(&npy("negative_index.npy"), &["negative_index.npy", "row 3", "reference index -2 is negative", "-1 marks"]);
    // (a pickle names an array's dtype only at its first use, by byte order alone: a first
    // float array reads as indices far out of range, refused where a later one names its kind)
    for file in ["big_endian_items.npy", "float_items.npy"] {
        refuse(&npy(file), &[file, "no list of little-endian integers"]);
    }
    let not_npy = write(&tmp.path().join("gt.npy"), "query,references\n");
    refuse(&not_npy, &["gt.npy", "not a numpy .npy file", "numpy.save"]);
    // the object array's rows name queries that the folder lacks
    let short = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(short.path().join("query")).unwrap();
    for k in [5, 7] {
        std::fs::copy(Path::new(&f.query).join(name(k)), short.path().join("query").join(name(k))).unwrap();
    }
    let out = tmp.path().join("short");
    let o = loopgan(&[
        "seqslam",
        "--query",
        short.path().join("query").to_str().unwrap(),
        "--reference",
        &f.reference,
        "--ground-truth",
        &npy("vpr_bench.npy"),
        "--out",
        out.to_str().unwrap(),
        "--seq",
        "1",
        "--ds",
        "1",
        "--backend",
        "cpu",
    ]);
    assert_refused(&o, &["vpr_bench.npy", "row 2", "query index 2 is out of range"]);
}

/// A tiny grey PNG at `path` (its folders made), value `v`.
fn tiny_png(path: &Path, v: u8) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::GrayImage::from_pixel(4, 2, image::Luma([v])).save(path).unwrap();
}

/// The ground truth `gt` loads for the folders `query` and `reference` (every frame loaded).
fn load_gt(gt: loopgan::place::ground_truth::Source, query: &Path, reference: &Path) -> loopgan::Result<GroundTruth> {
    let names = |d: &Path| loopgan::data::load_folder(d, &Default::default()).unwrap().names;
    GroundTruth::load(&gt, query, &names(query), reference, &names(reference))
}

/// The layout of data/ground_truth/make_ground_truth.py with 4×2 frames: query/ holds
/// frames 5, 7, …, 35, ref/ frames 1..40 (named as the synthetic route names them).
fn npy_layout(dir: &Path) -> (PathBuf, PathBuf) {
    let (q, r) = (dir.join("query"), dir.join("ref"));
    for k in (5..=35).step_by(2) {
        tiny_png(&q.join(name(k)), k as u8);
    }
    for k in 1..=40 {
        tiny_png(&r.join(name(k)), k as u8);
    }
    (q, r)
}

fn sets(g: &GroundTruth) -> Vec<Vec<usize>> {
    (0..g.queries()).map(|q| g.references_of(q).to_vec()).collect()
}

#[test]
fn frames_in_section_subfolders_are_named_by_their_paths_relative_to_the_folder() {
    use loopgan::place::ground_truth::Source;
    let tmp = tempfile::tempdir().unwrap();
    let (q, r) = (tmp.path().join("query"), tmp.path().join("ref"));
    for (i, f) in ["s1/q001.png", "s1/q002.png", "s2/q001.png", "s2/q003.png"].iter().enumerate() {
        tiny_png(&q.join(f), 10 * i as u8);
    }
    for k in 0..6 {
        tiny_png(&r.join(format!("r{k:03}.png")), 40 * k as u8);
    }
    let csv = |text: &str| Source::Csv(PathBuf::from(write(&tmp.path().join("gt.csv"), text)));
    // relative paths, and a file name that only one section holds (q002, q003)
    let g = load_gt(
        csv("query,references\ns1/q001.png,r001.png\nq002.png,r002.png,r003.png\ns2/q001.png,\nq003.png,r005.png\n"),
        &q,
        &r,
    )
    .unwrap();
    assert_eq!(sets(&g), [vec![1], vec![2, 3], vec![], vec![5]]);
    // a file name two sections hold is refused, naming both
    let e = load_gt(csv("q001.png,r001.png\ns2/q001.png,\nq002.png,\nq003.png,\n"), &q, &r).unwrap_err().to_string();
    for want in ["gt.csv", "line 1", "`q001.png`", "s1/q001.png", "s2/q001.png", "relative"] {
        assert!(e.contains(want), "lacks {want:?}: {e}");
    }
}

#[test]
fn a_byte_order_mark_is_no_part_of_the_first_name_and_a_misspelt_first_line_is_no_header() {
    use loopgan::place::ground_truth::Source;
    let tmp = tempfile::tempdir().unwrap();
    let (q, r) = npy_layout(tmp.path());
    let rows: String = (5..=35).step_by(2).map(|k| format!("{},{}\n", name(k), name(k))).collect();
    let csv = |file: &str, text: &str| Source::Csv(PathBuf::from(write(&tmp.path().join(file), text)));
    let plain = load_gt(csv("plain.csv", &rows), &q, &r).unwrap();
    assert_eq!(plain.references_of(0), [4]);
    // spreadsheet programs start a UTF-8 CSV with a byte-order mark (here before a data line)
    let bom = load_gt(csv("bom.csv", &format!("\u{feff}{rows}")), &q, &r).unwrap();
    assert_eq!(bom, plain);
    // and so do positions files: frame k at (k, 0), correct within radius 0
    let pos = |file: &str, ks: Vec<usize>| {
        let t: String = ks.iter().map(|&k| format!("{},{k},0\n", name(k))).collect();
        PathBuf::from(write(&tmp.path().join(file), &format!("\u{feff}{t}")))
    };
    let (pq, pr) = (pos("pos_q.csv", (5..=35).step_by(2).collect()), pos("pos_r.csv", (1..=40).collect()));
    let by_position = load_gt(Source::Positions { query: pq, reference: pr, radius: 0.0 }, &q, &r).unwrap();
    assert_eq!(by_position, plain);
    // a first line naming no frame because its name is misspelt is a row, reported as such
    let misspelt = rows.replacen(&format!("{},{}", name(5), name(5)), "images-00005.pnx,", 1);
    let e = load_gt(csv("misspelt.csv", &misspelt), &q, &r).unwrap_err().to_string();
    for want in ["misspelt.csv", "line 1", "images-00005.pnx", "is no image"] {
        assert!(e.contains(want), "lacks {want:?}: {e}");
    }
    assert!(!e.contains("has no line"), "{e}");
}

#[test]
fn numpy_rows_that_share_objects_load_and_minus_one_marks_no_correct_reference() {
    use loopgan::place::ground_truth::Source;
    let tmp = tempfile::tempdir().unwrap();
    let (q, r) = npy_layout(tmp.path());
    let load = |file: &str| load_gt(Source::Npy(PathBuf::from(npy(file))), &q, &r);
    let want: Vec<Vec<usize>> = (0..16).map(|i| vec![2 * i + 3, 2 * i + 4, 2 * i + 5]).collect();
    assert_eq!(sets(&load("vpr_bench_numpy_items.npy").unwrap()), want, "the layout's sets");
    // queries 4m..4m+3 share one array [4m, 4m + 1] (numpy 2, pickle protocol 4, memoised)
    let shared: Vec<Vec<usize>> = (0..16).map(|i| vec![4 * (i / 4), 4 * (i / 4) + 1]).collect();
    assert_eq!(sets(&load("vpr_bench_shared_rows.npy").unwrap()), shared);
    // -1 (a Python int, a list, an array) marks queries 2, 4 and 6 as having no correct reference
    let mut none = want.clone();
    for i in [2, 4, 6] {
        none[i].clear();
    }
    let g = load("vpr_bench_no_match.npy").unwrap();
    assert_eq!(sets(&g), none);
    assert_eq!(g.matchable(), 13);
    // a copy of a row (the same objects) lists its query twice
    let e = load("vpr_bench_duplicate_row.npy").unwrap_err().to_string();
    for want in ["vpr_bench_duplicate_row.npy", "row 5", &format!("`{}` is listed twice", name(11)), "row 3"] {
        assert!(e.contains(want), "lacks {want:?}: {e}");
    }
    assert!(!e.contains("Python 3"), "{e}");
}
