//! Every command's outputs, through the binary (README: "What loopgan refuses"): an output
//! that is, or lies inside, an input is refused before any work; a failed or interrupted
//! `match` never leaves a broken `--out`; a second writer of one output is refused naming the
//! first; temp files of dead writers are swept; `--follow --idle` matches what is there.

mod common;

use common::{assert_refused, loopgan, text};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// Frame pairs of the shared route: enough that a `match` is still running when it is
/// interrupted after its first rows.
const FRAMES: usize = 160;

/// A synthetic route, a tiny model trained two steps on it and a map of its summer frames,
/// made once for the whole file (each test writes only under its own folder).
struct Fixture {
    _dir: tempfile::TempDir,
    route: PathBuf,
    ck: PathBuf,
    map: PathBuf,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let route = dir.path().join("route");
        let o = loopgan(&["synth", "--out", p(&route), "--frames", &FRAMES.to_string()]);
        assert!(o.status.success(), "{}", text(&o));
        let run = dir.path().join("run");
        let (s, w) = (route.join("summer"), route.join("winter"));
        let o = loopgan(
            &[
                &["train", "--a", p(&s), "--b", p(&w), "--out", p(&run), "--steps", "2", "--sample-every", "0"][..],
                &TINY,
            ]
            .concat(),
        );
        assert!(o.status.success(), "{}", text(&o));
        let ck = run.join("checkpoint.safetensors");
        let map = dir.path().join("map.safetensors");
        let o = loopgan(&["index", "--checkpoint", p(&ck), "--reference", p(&s), "--out", p(&map), "--backend", "cpu"]);
        assert!(o.status.success(), "{}", text(&o));
        Fixture { _dir: dir, route, ck, map }
    })
}

const TINY: [&str; 8] = ["--base-channels", "2", "--feature-dim", "4", "--batch", "4", "--backend", "cpu"];

/// The arguments of `match` on the shared map into `out`, `extra` after them.
fn match_args<'a>(f: &'a Fixture, query: &'a Path, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["match", "--map", p(&f.map), "--checkpoint", p(&f.ck), "--query", p(query), "--out", p(out)];
    a.extend_from_slice(&["--backend", "cpu"]);
    a.extend_from_slice(extra);
    a
}

/// A route of `frames` pairs of its own in `dir`: (summer, winter).
fn own_route(dir: &Path, frames: usize) -> (PathBuf, PathBuf) {
    let o = loopgan(&["synth", "--out", p(dir), "--frames", &frames.to_string()]);
    assert!(o.status.success(), "{}", text(&o));
    (dir.join("summer"), dir.join("winter"))
}

/// Every file under `dir` (relative path, bytes), sorted.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let path = e.unwrap().path();
            if path.is_dir() {
                todo.push(path);
            } else {
                out.push((path.strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(&path).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// The names in `dir` other than `keep`: what a command left beside its output.
fn leftovers(dir: &Path, keep: &[&str]) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !keep.contains(&n.as_str()))
        .collect();
    names.sort();
    names
}

#[test]
fn an_output_that_is_or_lies_inside_an_input_is_refused_and_the_input_kept() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let r = tmp.path().join("r");
    let (s, w) = own_route(&r, 8);
    let map = tmp.path().join("map.safetensors");
    std::fs::copy(&f.map, &map).unwrap();
    let link = tmp.path().join("link.csv");
    std::fs::hard_link(&map, &link).unwrap();
    let (route_before, map_before) = (snapshot(&r), std::fs::read(&map).unwrap());
    let ck = p(&f.ck);
    let frame = |dir: &Path| dir.join("images-00004.png");
    let in_w = frame(&w);
    let mut m = match_args(f, &w, &in_w, &[]);
    m[2] = p(&map);
    assert_refused(&loopgan(&m), &["--out", "lies inside --query", "give another --out"]);
    let mut m = match_args(f, &w, &link, &[]);
    m[2] = p(&map);
    assert_refused(&loopgan(&m), &["--out", "is the same file as --map", "give another --out"]);
    let in_s = frame(&s);
    let o = loopgan(&["index", "--checkpoint", ck, "--reference", p(&s), "--out", p(&in_s), "--backend", "cpu"]);
    assert_refused(&o, &["--out", "lies inside --reference", "give another --out"]);
    let place = |cmd: &str, out: &Path, extra: &[&str]| {
        let a = [cmd, "--query", p(&w), "--reference", p(&s), "--out", p(out), "--seq", "1", "--backend", "cpu"];
        loopgan(&[&a[..], extra].concat())
    };
    assert_refused(&place("seqslam", &s, &[]), &["--out", "is the folder of --reference", "give another --out"]);
    let o = place("eval", &w, &["--checkpoint", ck]);
    assert_refused(&o, &["--out", "is the folder of --query", "give another --out"]);
    let o = loopgan(&[&["train", "--a", p(&s), "--b", p(&w), "--out", p(&s), "--steps", "1"][..], &TINY].concat());
    assert_refused(&o, &["--out", "is the folder of --a", "give another --out"]);
    let o = loopgan(
        &[&["train", "--a", p(&s), "--b", p(&w), "--out", p(&w.join("run")), "--steps", "1"][..], &TINY].concat(),
    );
    assert_refused(&o, &["--out", "lies inside --b"]);
    let io = ["--checkpoint", ck, "--input", p(&w), "--backend", "cpu"];
    let o = loopgan(&[&["translate", "--direction", "b2a", "--out", p(&w.join("t"))][..], &io].concat());
    assert_refused(&o, &["--out", "lies inside --input"]);
    let o = loopgan(&[&["features", "--domain", "a", "--out", p(&w.join("f.safetensors"))][..], &io].concat());
    assert_refused(&o, &["--out", "lies inside --input"]);
    let o = loopgan(&[&["experiment", "--data", p(&r), "--out", p(&s), "--steps", "1"][..], &TINY].concat());
    assert_refused(&o, &["--out", "is the folder of --data"]);
    let golden = tmp.path().join("golden");
    std::fs::create_dir(&golden).unwrap();
    let o = loopgan(&["audit", "--backend", "cpu", "--golden", p(&golden), "--json", p(&golden.join("a.json"))]);
    assert_refused(&o, &["--json", "lies inside --golden"]);
    assert!(std::fs::read_dir(&golden).unwrap().next().is_none(), "audit wrote into --golden");
    let o = loopgan(&["seal", "--checkpoint", p(&map), "--out", p(&link)]);
    assert_refused(&o, &["--out", "is the same file as --checkpoint"]);
    assert!(snapshot(&r) == route_before, "a file of the route was changed, added or removed");
    assert_eq!(std::fs::read(&map).unwrap(), map_before, "the map was changed");
}

#[test]
fn a_match_that_fails_leaves_an_existing_out_untouched() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("matches.csv");
    let kept = b"query,query_name\n0,precious\n";
    std::fs::write(&out, kept).unwrap();
    let broken = tmp.path().join("broken");
    std::fs::create_dir(&broken).unwrap();
    for i in 1..=5 {
        let name = format!("images-{i:05}.png");
        let bytes = std::fs::read(f.route.join("winter").join(&name)).unwrap();
        let len = if i == 4 { bytes.len() / 2 } else { bytes.len() };
        std::fs::write(broken.join(&name), &bytes[..len]).unwrap();
    }
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let winter = f.route.join("winter");
    let cases: [(&str, &Path, &[&str]); 4] = [
        ("a truncated PNG", &broken, &[]),
        ("a missing folder", &tmp.path().join("missing"), &[]),
        ("an empty folder", &empty, &[]),
        ("--frames past the end", &winter, &["--frames", "1:1000"]),
    ];
    for (what, query, extra) in cases {
        let o = loopgan(&match_args(f, query, &out, extra));
        assert_eq!(o.status.code(), Some(1), "{what}: {}", text(&o));
        assert_eq!(std::fs::read(&out).unwrap(), kept, "{what}: the existing --out was changed: {}", text(&o));
        assert_eq!(leftovers(tmp.path(), &["matches.csv", "broken", "empty"]), Vec::<String>::new(), "{what}");
    }
}

/// A spawned `loopgan`, killed if the test ends (or fails) before it does.
struct Running(Option<std::process::Child>);

impl Running {
    fn spawn(args: &[&str]) -> Self {
        let child = Command::new(env!("CARGO_BIN_EXE_loopgan"))
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        Running(Some(child))
    }

    fn child(&mut self) -> &mut std::process::Child {
        self.0.as_mut().unwrap()
    }

    fn wait(mut self) -> Output {
        self.0.take().unwrap().wait_with_output().unwrap()
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Sends `signal` to the running `child`.
fn signal(child: &std::process::Child, signal: libc::c_int) {
    // SAFETY: kill only sends a signal to the process the test started
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, signal) }, 0);
}

#[test]
fn a_second_writer_of_one_out_is_refused_naming_the_first() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("matches.csv");
    // the first writer watches a folder that stays empty: it holds --out until Ctrl-C
    let stream = tmp.path().join("stream");
    let mut first = Running::spawn(&match_args(f, &stream, &out, &["--follow", "--idle", "60"]));
    let mut stderr = std::io::BufReader::new(first.child().stderr.take().unwrap());
    let mut seen = String::new();
    while !seen.contains("watching") {
        let mut line = String::new();
        let n = std::io::BufRead::read_line(&mut stderr, &mut line).unwrap();
        assert!(n > 0, "the first writer ended before watching: {seen}");
        seen += &line;
    }
    let o = loopgan(&match_args(f, &f.route.join("winter"), &out, &["--frames", "1:5"]));
    let pid = first.child().id();
    assert_refused(&o, &["is being written by another loopgan process", &format!("PID {pid}"), "another --out"]);
    signal(first.child(), libc::SIGINT);
    let o = first.wait();
    assert!(o.status.success(), "{:?} {}", o.status, text(&o));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 1, "the first writer's header alone");
    // the first writer gone, its output is free again
    let o = loopgan(&match_args(f, &f.route.join("winter"), &out, &["--frames", "1:5"]));
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 6);
    assert_eq!(leftovers(tmp.path(), &["matches.csv"]), Vec::<String>::new());
}

#[test]
fn ctrl_c_during_match_keeps_whole_rows_and_says_so() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let winter = f.route.join("winter");
    let whole = tmp.path().join("whole.csv");
    let o = loopgan(&match_args(f, &winter, &whole, &[]));
    assert!(o.status.success(), "{}", text(&o));
    let whole = std::fs::read_to_string(&whole).unwrap();
    let out = tmp.path().join("matches.csv");
    let mut child = Running::spawn(&match_args(f, &winter, &out, &[]));
    // interrupted once a few rows are written (into the temp file, or --out itself)
    let temp = tmp.path().join(format!(".matches.csv.tmp-{}", child.child().id()));
    let rows = |p: &Path| std::fs::read_to_string(p).map(|t| t.matches('\n').count()).unwrap_or(0);
    let t = std::time::Instant::now();
    while rows(&temp).max(rows(&out)) < 4 {
        assert!(t.elapsed().as_secs() < 60, "no rows after 60 s");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    signal(child.child(), libc::SIGINT);
    let o = child.wait();
    assert_eq!(o.status.code(), Some(130), "{:?}: {}", o.status, text(&o));
    assert!(text(&o).contains("Ctrl-C: stopped after"), "{}", text(&o));
    let got = std::fs::read_to_string(&out).unwrap();
    let n = got.lines().count() - 1;
    assert!((3..FRAMES).contains(&n), "{n} rows: the run was not interrupted mid-way");
    assert!(got.ends_with('\n'), "the last row was cut: {:?}", got.lines().last());
    assert!(whole.starts_with(&got), "the rows kept are not the whole run's first {n}");
    assert!(text(&o).contains(&format!("stopped after {n} of {FRAMES} query frames")), "{}", text(&o));
    assert_eq!(leftovers(tmp.path(), &["matches.csv", "whole.csv"]), Vec::<String>::new());
}

/// A PID no process has: that of a child that has finished.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().unwrap();
    c.wait().unwrap();
    c.id()
}

#[test]
fn index_sweeps_the_temp_files_dead_writers_left_beside_its_map() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("map.safetensors");
    let dead = format!(".map.safetensors.tmp-{}", dead_pid());
    let other_dead = format!(".other.csv.tmp-{}", dead_pid());
    // a temp file whose writer is alive (this test) is someone's write in progress
    let alive = format!(".map.safetensors.tmp-{}", std::process::id());
    for name in [&dead, &other_dead, &alive] {
        std::fs::write(tmp.path().join(name), vec![7u8; 4096]).unwrap();
    }
    let summer = f.route.join("summer");
    let o = loopgan(&[
        "index",
        "--checkpoint",
        p(&f.ck),
        "--reference",
        p(&summer),
        "--out",
        p(&out),
        "--frames",
        "1:8",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(leftovers(tmp.path(), &["map.safetensors"]), vec![alive], "dead writers' temp files were left");
}

#[test]
fn follow_with_a_tiny_idle_on_a_full_folder_matches_its_frames() {
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let query = tmp.path().join("query");
    std::fs::create_dir(&query).unwrap();
    for i in 1..=6 {
        let name = format!("images-{i:05}.png");
        std::fs::copy(f.route.join("winter").join(&name), query.join(&name)).unwrap();
    }
    let out = tmp.path().join("matches.csv");
    let o: Output = loopgan(&match_args(f, &query, &out, &["--follow", "--idle", "1e-300"]));
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("matched 6 query frames"), "{}", text(&o));
    assert!(!text(&o).contains("no query frame arrived"), "{}", text(&o));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 7);
}

/// An `--out` that is a device or a pipe is refused: the temp file renamed over it would turn
/// it into a regular file (as root, `/dev/null`). A FIFO stands in for the device here.
#[test]
fn an_output_that_is_not_a_regular_file_is_refused_and_kept() {
    use std::os::unix::fs::FileTypeExt;
    let f = fixture();
    let tmp = tempfile::tempdir().unwrap();
    let fifo = tmp.path().join("pipe.csv");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success(), "mkfifo failed");
    let o = loopgan(&match_args(f, &f.route.join("winter"), &fifo, &[]));
    assert_refused(&o, &["--out", "is not a regular file", "give the path of a file to write"]);
    let o = loopgan(&["index", "--checkpoint", p(&f.ck), "--reference", p(&f.route.join("summer")), "--out", p(&fifo)]);
    assert_refused(&o, &["--out", "is not a regular file"]);
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the pipe was replaced");
    assert_eq!(leftovers(tmp.path(), &["pipe.csv"]), Vec::<String>::new());
}
