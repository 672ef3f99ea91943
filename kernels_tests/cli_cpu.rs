//! The command line on the CPU backend: `--backend cpu` never touches wgpu (on a
//! machine without a session bus, probing lavapipe makes Mesa print "error:
//! XDG_RUNTIME_DIR is invalid or not set", which reads like a failure), and a forced
//! sgemm path (`LOOPGAN_SGEMM_ISA`) is checked and reported.

mod common;

use common::text;
use std::process::{Command, Output};

/// Runs `loopgan args` with XDG_RUNTIME_DIR unset (as on a headless machine) and `env` set.
fn run(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_loopgan"));
    c.args(args).env_remove("XDG_RUNTIME_DIR").env_remove("LOOPGAN_SGEMM_ISA");
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// Whether probing the GPU is visible in a command's output on this machine.
fn probed(o: &Output) -> bool {
    text(o).contains("XDG_RUNTIME_DIR")
}

#[test]
fn backend_cpu_never_probes_the_gpu_adapter() {
    // with Mesa installed, probing the adapter shows: the checks below can then fail
    let adapters = run(&["adapters"], &[]);
    eprintln!("probing is visible here: {}", probed(&adapters));

    let tmp = tempfile::tempdir().unwrap();
    let route = tmp.path().join("route");
    let (summer, winter) = (route.join("summer"), route.join("winter"));
    let (s, w) = (summer.to_str().unwrap(), winter.to_str().unwrap());
    let dir = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let (rep, runf) = (dir("report"), dir("run"));
    let ckpt = tmp.path().join("run").join("checkpoint.safetensors");
    let ckpt = ckpt.to_str().unwrap().to_string();
    let translated = dir("translated");
    let synth = run(&["synth", "--out", route.to_str().unwrap(), "--frames", "40"], &[]);
    assert!(synth.status.success(), "{}", text(&synth));
    let tiny = ["--base-channels", "2", "--feature-dim", "4", "--batch", "4"];
    let commands: Vec<Vec<&str>> = vec![
        vec!["audit", "--backend", "cpu", "--golden", "data/golden", "--golden-only"],
        vec!["seqslam", "--query", w, "--reference", s, "--out", &rep, "--seq", "1,5", "--ds", "4", "--backend", "cpu"],
        [&["train", "--a", s, "--b", w, "--out", &runf, "--steps", "1", "--backend", "cpu"][..], &tiny].concat(),
        vec![
            "translate",
            "--checkpoint",
            &ckpt,
            "--direction",
            "b2a",
            "--input",
            w,
            "--out",
            &translated,
            "--backend",
            "cpu",
        ],
        [
            &["bench", "--backend", "cpu", "--size", "32x16", "--channels", "1", "--reps", "1"][..],
            &["--base-channels", "2", "--feature-dim", "4", "--batch", "2"],
        ]
        .concat(),
    ];
    for args in commands {
        let o = run(&args, &[]);
        assert!(o.status.success(), "loopgan {}:\n{}", args.join(" "), text(&o));
        assert!(!probed(&o), "loopgan {} probed the GPU adapter:\n{}", args.join(" "), text(&o));
    }
}

#[test]
fn a_forced_sgemm_path_is_checked_and_reported() {
    let o = run(
        &["audit", "--backend", "cpu", "--golden", "data/golden", "--golden-only"],
        &[("LOOPGAN_SGEMM_ISA", "scalar")],
    );
    assert!(o.status.success() && text(&o).contains("sgemm path: scalar"), "{}", text(&o));
    let o = run(&["audit", "--backend", "cpu"], &[("LOOPGAN_SGEMM_ISA", "sse9")]);
    let t = text(&o);
    assert!(!o.status.success() && t.contains("LOOPGAN_SGEMM_ISA=sse9") && t.contains("scalar"), "{t}");
    if !loopgan::cpu::gemm::Isa::Avx512.is_available() {
        let o = run(&["audit", "--backend", "cpu"], &[("LOOPGAN_SGEMM_ISA", "avx512")]);
        assert!(!o.status.success() && text(&o).contains("cannot run"), "{}", text(&o));
    }
}

#[test]
fn seqslam_quantise_is_said_in_the_report() {
    let tmp = tempfile::tempdir().unwrap();
    let route = tmp.path().join("route");
    let synth = run(&["synth", "--out", route.to_str().unwrap(), "--frames", "30"], &[]);
    assert!(synth.status.success(), "{}", text(&synth));
    let (s, w) = (route.join("summer"), route.join("winter"));
    for quantise in [false, true] {
        let out = tmp.path().join(format!("report-{quantise}"));
        let mut args = vec!["seqslam", "--query", w.to_str().unwrap(), "--reference", s.to_str().unwrap()];
        args.extend(["--out", out.to_str().unwrap(), "--seq", "1", "--ds", "4", "--backend", "cpu"]);
        if quantise {
            args.push("--quantise");
        }
        let o = run(&args, &[]);
        assert!(o.status.success(), "loopgan {}:\n{}", args.join(" "), text(&o));
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert_eq!(md.contains("SeqSLAM on quantised frames"), quantise, "{md}");
        assert!(md.contains("| seqslam-raw | 4 |"), "{md}");
    }
}
