//! `loopgan experiment` and `loopgan demo` end to end through the binary: the split,
//! training, the evaluation of every method into one run folder, and their errors.

mod common;

use common::{loopgan, text};
use loopgan::data::synth::{write, SynthConfig};
use loopgan::place::report::Report;
use std::path::Path;

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// What `experiment` and `demo` report: the default methods of `loopgan eval`.
const METHODS: [&str; 13] = loopgan::place::gan::DEFAULT_METHODS;

fn report(dir: &Path) -> Report {
    serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
}

#[test]
fn experiment_splits_trains_and_evaluates() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("route");
    write(&SynthConfig { frames: 160, width: 32, height: 16, channels: 1, seed: 3 }, &data).unwrap();
    let run = tmp.path().join("run");
    let tiny = ["--size", "32x16", "--channels", "1", "--base-channels", "4", "--feature-dim", "8", "--batch", "4"];
    let mut args = vec!["experiment", "--data", p(&data), "--out", p(&run), "--steps", "2", "--backend", "cpu"];
    args.extend_from_slice(&["--seq", "1,5", "--sample-every", "0"]);
    args.extend_from_slice(&tiny);
    let o = loopgan(&args);
    assert!(o.status.success(), "{}", text(&o));
    let out = text(&o);
    // the default split of 160 frames: a quarter for the test, a tenth for validation, the
    // rest halved between the seasons
    assert!(out.contains("split: test 1:40, summer 57:108, winter 109:160, validation 41:56"), "{out}");
    // the test is evaluated on the checkpoint chosen on the validation frames
    assert!(out.contains("best.safetensors") && out.contains("validation (frames 41:56"), "{out}");
    assert!(run.join("best.safetensors").exists() && run.join("val.csv").exists());
    assert!(out.contains("gan-features") && (out.contains("ahead") || out.contains("behind")), "{out}");
    let r = report(&run);
    for m in METHODS {
        let seqs: Vec<usize> = r.results.iter().filter(|x| x.method == m).map(|x| x.seq).collect();
        let want = if m.starts_with("seqslam") { vec![5] } else { vec![1, 5] };
        assert_eq!(seqs, want, "{m}: ds defaults to the sequence lengths above 1");
    }
    assert!(r.queries <= 40 && r.queries > 0, "only the test frames are evaluated: {}", r.queries);
    for f in ["checkpoint.safetensors", "losses.csv", "report.md", "pr_curves.png", "pr_seq1.png", "pr_seq5.png"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let grid = image::open(run.join("translations.png")).unwrap();
    assert_eq!(
        (grid.width(), grid.height()),
        (3 * 32 * 8, 8 * 16 * 8),
        "8 rows of query | translated | reference, 32-wide frames drawn 8× (at least 256 wide)"
    );

    // resuming continues the same run and evaluates again
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(!md.contains("quantised"), "{md}");
    args[6] = "4";
    args.push("--resume");
    // and its SeqSLAM on quantised frames, said in the report
    args.push("--quantise");
    let o = loopgan(&args);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("steps 2..4"), "{}", text(&o));
    let md = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(md.contains("SeqSLAM on quantised frames"), "{md}");

    // a split whose parts overlap is refused before anything is trained
    let o = loopgan(&[
        "experiment",
        "--data",
        p(&data),
        "--out",
        p(&tmp.path().join("bad")),
        "--test",
        "1:60",
        "--backend",
        "cpu",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("--test 1:60 and --train-a 57:108 overlap"), "{}", text(&o));
    assert!(!tmp.path().join("bad").join("checkpoint.safetensors").exists());

    // folders that are not frame-aligned
    let lopsided = tmp.path().join("lopsided");
    write(&SynthConfig { frames: 20, width: 32, height: 16, channels: 1, seed: 3 }, &lopsided).unwrap();
    std::fs::remove_file(lopsided.join("winter").join("images-00020.png")).unwrap();
    let o = loopgan(&["experiment", "--data", p(&lopsided), "--out", p(&run), "--backend", "cpu"]);
    assert!(!o.status.success() && text(&o).contains("frame-aligned"), "{}", text(&o));
}

#[test]
fn demo_runs_end_to_end_on_the_synthetic_route() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let o = loopgan(&["demo", "--out", p(&out), "--minutes", "0.05", "--backend", "cpu"]);
    assert!(o.status.success(), "{}", text(&o));
    let r = report(&out);
    for m in METHODS {
        assert!(r.results.iter().any(|x| x.method == m), "{m} missing from the report");
    }
    assert_eq!(r.tolerance, 1);
    for f in ["route/summer", "route/winter", "report.md", "pr_curves.png", "translations.png", "losses.png"] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    assert!(text(&o).contains("R@1 by sequence length"), "{}", text(&o));
    // 0.05 nominal minutes at 250 steps a minute
    assert!(text(&o).contains("trained steps 0..13 "), "{}", text(&o));
    // a second demo into the same folder refuses instead of overwriting the run
    let o = loopgan(&["demo", "--out", p(&out), "--minutes", "0.05", "--backend", "cpu"]);
    assert!(!o.status.success() && text(&o).contains("already holds a demo run"), "{}", text(&o));
    let o = loopgan(&["demo", "--out", p(&tmp.path().join("x")), "--minutes=0"]);
    assert!(!o.status.success() && text(&o).contains("--minutes must be a positive"), "{}", text(&o));
}
