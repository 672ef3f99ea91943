//! `loopgan match`: a stream of query frames matched against a map, one frame at a time.

use super::args::{resolve, skipped_note, FolderArgs};
use anyhow::Context;
use loopgan::bench::{self, machine::Reading};
use loopgan::data::{domain, watch::Watch, Domain};
use loopgan::nn::model::Gan;
use loopgan::output::{self, AtomicFile, Output};
use loopgan::place::map::{CheckpointId, Describer, Map, QueryStats};
use loopgan::place::online::{Online, Options};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// The map from `loopgan index`.
    #[arg(long)]
    map: PathBuf,
    /// The checkpoint the map was built with (another one is refused).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Folder of query frames, matched in sorted file-name order as a stream; frames of
    /// another size are resized to the model's.
    #[arg(long)]
    query: PathBuf,
    /// The CSV to write, one row per query frame: query (0-based, in stream order), query_name,
    /// reference (0-based row of the map), reference_name, distance (cosine, whole
    /// descriptors), confidence (1 − best / best outside ± --window), frames (in the sequence
    /// used), and with --threshold closure (true/false). Written whole: the rows go to
    /// `.NAME.tmp-PID` beside it, renamed over it at the end, so a run that fails leaves an
    /// existing file as it was; Ctrl-C keeps the rows so far, each whole (exit 130).
    #[arg(long)]
    out: PathBuf,
    /// Match sequences of the current and the N − 1 previous frames (1: single frames).
    #[arg(long, default_value_t = 1)]
    seq: usize,
    /// Loop-closure decisions: a column `closure`, true where the confidence is ≥ T.
    #[arg(long)]
    threshold: Option<f64>,
    /// The confidence compares the best match with the best outside ± this many references.
    #[arg(long, default_value_t = 5)]
    window: usize,
    /// Sequences: sum the distance columns as they are, without SeqSLAM's contrast enhancement.
    #[arg(long)]
    no_enhance: bool,
    /// Standardise the frames with the stream's statistics so far (running, the default: frame
    /// t with frames 1..=t, the map's as a prior; the better on the Nordland sample's validation
    /// frames, 0.887 against 0.773 R@1 at n = 1) or with the map's (map).
    #[arg(long, value_enum, default_value = "running")]
    query_stats: QueryStats,
    /// Maps with --dims: re-rank this many nearest references on the full descriptors (0: off).
    #[arg(long, default_value_t = 64)]
    rerank: usize,
    /// Keep watching --query for new frames (a camera writing into it), matching each as it
    /// appears, a row written and flushed at once into the temp file beside --out (renamed
    /// into place at the end); ends at Ctrl-C or after --idle seconds.
    #[arg(long)]
    follow: bool,
    /// With --follow: stop after this many seconds without a new frame (a frame still being
    /// written counts as arriving).
    #[arg(long, requires = "follow")]
    idle: Option<f64>,
    #[command(flatten)]
    folder: FolderArgs,
}

/// How often --follow looks for new frames.
const POLL_MS: u64 = 50;

/// A CSV field: quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The median, mean and 95th percentile of `v` (seconds), in ms.
fn summary(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let at = |q: f64| s[((s.len() - 1) as f64 * q).round() as usize] * 1e3;
    (at(0.5), s.iter().sum::<f64>() / s.len() as f64 * 1e3, at(0.95))
}

impl Args {
    pub fn run(self) -> anyhow::Result<()> {
        if let Some(t) = self.threshold.filter(|t| !t.is_finite()) {
            anyhow::bail!("--threshold {t}: give a finite confidence (matches with confidence ≥ it are closures)");
        }
        let inputs = [
            ("--map", self.map.as_path()),
            ("--checkpoint", self.checkpoint.as_path()),
            ("--query", self.query.as_path()),
        ];
        let _out = output::claim(&[Output::File("--out", &self.out)], &inputs)?;
        let m = Map::load(&self.map)?;
        let backend = resolve(self.folder.backend)?;
        let (mut gan, ckpt) = Gan::load(&self.checkpoint, backend)?;
        m.check_checkpoint(&self.map, &CheckpointId::of_loaded(&ckpt))?;
        if gan.config != m.config {
            anyhow::bail!(
                "{}: the map's model config {:?} is not the checkpoint's {:?}",
                self.map.display(),
                m.config,
                gan.config
            );
        }
        let opts = Options { seq: self.seq, window: self.window, enhance: !self.no_enhance, rerank: self.rerank };
        let mut online = Online::new(&m, opts)?;
        let mut describer = Describer::new(&m, self.query_stats);
        if self.follow && self.folder.frames.is_some() {
            anyhow::bail!(
                "--frames and --follow both given: a watched folder is matched as frames arrive; drop --frames"
            );
        }
        if let Some(i) = self.idle.filter(|i| !i.is_finite() || *i <= 0.0) {
            anyhow::bail!("--idle {i}: give a positive number of seconds");
        }
        let shape = gan.config.image_shape();
        // read before --out is started: a folder that cannot be read leaves it as it was
        let queries = match self.follow {
            true => None,
            false => Some(domain::load(&self.query, shape, self.folder.frames, self.folder.skip_bad)?),
        };
        // Ctrl-C stops between two rows, so every row written is whole
        static STOP: AtomicBool = AtomicBool::new(false);
        ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;
        // the rows go to a temp file beside --out, renamed over it at the end (or at Ctrl-C)
        let mut csv = AtomicFile::create(&self.out)?;
        let closure = if self.threshold.is_some() { ",closure" } else { "" };
        writeln!(csv, "query,query_name,reference,reference_name,distance,confidence,frames{closure}")?;
        let (mut describe, mut matching) = (Vec::new(), Vec::new());
        let mut closures = 0;
        let (start, reading) = (Instant::now(), Reading::now());
        let cpu0 = loopgan::profile::process_cpu_seconds();
        let mut n = 0;
        let temp = csv.temp().to_path_buf();
        // the stream: frame t alone is described, then matched with what came before
        let mut one = |name: &str, frame: &Domain, csv: &mut AtomicFile| -> anyhow::Result<()> {
            let t0 = Instant::now();
            let d = describer.describe(&mut gan, frame)?;
            let t1 = Instant::now();
            let r = online.push(d.row(0))?;
            let t2 = Instant::now();
            describe.push((t1 - t0).as_secs_f64());
            matching.push((t2 - t1).as_secs_f64());
            write!(
                csv,
                "{n},{},{},{},{:.6},{:.6},{}",
                field(name),
                r.reference,
                field(&m.names[r.reference]),
                r.distance,
                r.confidence,
                r.frames
            )?;
            if let Some(th) = self.threshold {
                let yes = r.confidence >= th;
                closures += yes as usize;
                write!(csv, ",{yes}")?;
            }
            writeln!(csv)?;
            // a reader tailing the temp file sees each row as it is decided
            csv.flush().with_context(|| format!("writing {}", temp.display()))?;
            n += 1;
            Ok(())
        };
        let (skipped, total) = if let Some((queries, names, skipped)) = queries {
            for (t, name) in names.iter().enumerate() {
                if STOP.load(Ordering::SeqCst) {
                    break;
                }
                one(name, &queries.select(&[t]), &mut csv)?;
            }
            (skipped, Some(names.len()))
        } else {
            eprintln!(
                "watching {} for new frames (Ctrl-C{} to stop); the rows go to {} until the end",
                self.query.display(),
                self.idle.map(|i| format!(", or {i} s without a frame,")).unwrap_or_default(),
                csv.temp().display()
            );
            let mut w = Watch::new(&self.query, shape, self.folder.skip_bad);
            let mut last = Instant::now();
            while !STOP.load(Ordering::SeqCst) {
                let arrived = w.poll()?;
                if arrived.is_empty() {
                    if w.waiting() > 0 {
                        last = Instant::now(); // a frame on its way is not idleness
                    } else if self.idle.is_some_and(|i| last.elapsed().as_secs_f64() >= i) {
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(POLL_MS));
                    continue;
                }
                for a in arrived {
                    one(&a.name, &a.frame, &mut csv)?;
                }
                last = Instant::now();
            }
            (w.skipped.len(), None)
        };
        let stopped = STOP.load(Ordering::SeqCst);
        if let (true, Some(total)) = (stopped, total) {
            // without --follow Ctrl-C is an interruption: the whole rows so far, exit 130
            if n == 0 {
                drop(csv);
                eprintln!("Ctrl-C before the first query frame was matched: {} is left as it was", self.out.display());
            } else {
                csv.commit()?;
                eprintln!(
                    "Ctrl-C: stopped after {n} of {total} query frames; {} holds their rows, each whole \
                     (run again for all {total})",
                    self.out.display()
                );
            }
            drop(_out);
            std::process::exit(130);
        }
        csv.commit()?;
        let cpu = loopgan::profile::process_cpu_seconds().zip(cpu0).map(|(b, a)| b - a);
        let wall = start.elapsed().as_secs_f64();
        if n == 0 {
            let why = match (stopped, self.idle) {
                (true, _) => "Ctrl-C came before any query frame arrived".to_string(),
                (false, Some(i)) => format!("no query frame arrived within --idle {i} s"),
                (false, None) => "no query frame was read".to_string(),
            };
            println!(
                "{why} in {}{}; {} holds the header only",
                self.query.display(),
                skipped_note(skipped),
                self.out.display()
            );
            return Ok(());
        }
        println!(
            "matched {n} query frames against {} references ({}{}{}) into {}{}",
            m.len(),
            m.method,
            if self.seq > 1 { format!(", sequences of {}", self.seq) } else { ", single frames".into() },
            self.threshold.map(|t| format!(", {closures} closures at confidence ≥ {t}")).unwrap_or_default(),
            self.out.display(),
            skipped_note(skipped)
        );
        let (d, mt) = (summary(&describe), summary(&matching));
        let total: Vec<f64> = describe.iter().zip(&matching).map(|(a, b)| a + b).collect();
        let tot = summary(&total);
        println!(
            "time per query frame (describe + match): {:.2} + {:.2} = {:.2} ms median, {:.2} + {:.2} = {:.2} ms mean, \
             {:.2} ms at the 95th percentile",
            d.0, mt.0, tot.0, d.1, mt.1, tot.1, tot.2
        );
        println!(
            "on {}{}{}",
            bench::adapter_description(backend).unwrap_or_else(|_| backend.to_string()),
            cpu.map(|c| format!("; {:.2} ms of CPU time a frame", c / n as f64 * 1e3)).unwrap_or_default(),
            reading
                .zip(Reading::now())
                .and_then(|(a, b)| a.share_until(&b))
                .map(|s| format!("; {}", s.describe()))
                .unwrap_or_default()
        );
        let _ = wall;
        Ok(())
    }
}
