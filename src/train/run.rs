//! The run folder (README § The coupled GANs): `checkpoint.safetensors`, `losses.csv`,
//! `samples/` translation grids and `losses.png`.
//!
//! One run at a time: [`RunFolder::open`] takes an exclusive lock on the folder's `.lock`
//! (`flock`, which the kernel drops when the process ends, however it ends, so no lock outlives
//! its run) and writes its PID there; a second run on the folder is refused with that PID.
//! Under the lock it sweeps the temp files of writes that a process that is gone never
//! finished.

use super::{csv_log, Losses, LOSS_COLUMNS, OLDER_LOSS_COLUMNS};
use crate::data::image_io;
use crate::error::{Error, Result};
use crate::infer;
use crate::nn::checkpoint;
use crate::nn::model::Gan;
use crate::tensor::Tensor;
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

/// A run folder on disk, held (locked) for as long as this value lives.
pub struct RunFolder {
    pub dir: PathBuf,
    /// The open `.lock`, which holds the folder's lock.
    _lock: std::fs::File,
}

/// The lock file's name in the run folder.
pub const LOCK_FILE: &str = ".lock";

/// Takes the exclusive lock of `dir` (which exists) without waiting, writing this process's
/// PID into the lock file; a folder another run holds is [`Error::FolderInUse`].
fn lock(dir: &Path) -> Result<std::fs::File> {
    let path = dir.join(LOCK_FILE);
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| ferr(&path, format!("cannot open the run folder's lock file: {e}")))?;
    loop {
        // SAFETY: flock only reads the descriptor, which `f` keeps open
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
            break;
        }
        let e = std::io::Error::last_os_error();
        match e.raw_os_error() {
            Some(libc::EINTR) => continue,
            Some(libc::EWOULDBLOCK) => {
                return Err(Error::FolderInUse { dir: dir.display().to_string(), pid: holder(&mut f) })
            }
            _ => {
                return Err(ferr(
                    &path,
                    format!("cannot lock the run folder ({e}); put --out on a file system that supports file locks"),
                ))
            }
        }
    }
    let pid = format!("{}\n", std::process::id());
    f.set_len(0)
        .and_then(|_| f.rewind())
        .and_then(|_| f.write_all(pid.as_bytes()))
        .map_err(|e| ferr(&path, format!("cannot write the lock file: {e}")))?;
    Ok(f)
}

/// The PID the holder of a lock wrote into the lock file `f` (which it writes just after
/// taking the lock: a few tries while it is still empty).
fn holder(f: &mut std::fs::File) -> Option<u32> {
    for _ in 0..20 {
        let mut text = String::new();
        if f.rewind().is_ok() && f.read_to_string(&mut text).is_ok() {
            if let Ok(pid) = text.trim().parse() {
                return Some(pid);
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    None
}

/// Whether process `pid` is gone: only a definite "no such process" says so (a process of
/// another user, or a zombie, is still there).
fn process_gone(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 sends nothing; it only asks whether the process exists
    let r = unsafe { libc::kill(pid, 0) };
    r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Removes the temp files in `dir` ([`checkpoint::write_atomic`]'s `.NAME.tmp-PID`) whose
/// process is gone: a write that never finished (killed, or before failed writes cleaned up
/// after themselves). Best effort: a file that cannot be removed stays.
fn sweep_temp_files(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(checkpoint::temp_file_pid) else { continue };
        if entry.file_type().is_ok_and(|t| t.is_file()) && process_gone(pid) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

fn losses_header() -> String {
    format!("step,{}", LOSS_COLUMNS.join(","))
}

fn losses_line(step: u64, values: &[f32]) -> String {
    format!("{step},{}", values.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(","))
}

fn ferr(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.to_string() }
}

impl RunFolder {
    /// Creates (or, resuming, opens) the folder and its `samples/` and takes its lock (see the
    /// module doc) for as long as the value lives: a folder another run holds is
    /// [`Error::FolderInUse`]. A new run refuses a folder that already holds a checkpoint, so
    /// nothing is overwritten by accident. Temp files of gone processes are removed.
    pub fn open(dir: &Path, resume: bool) -> Result<Self> {
        let checkpoint = Self::checkpoint_in(dir);
        let missing = || ferr(&checkpoint, "--resume needs this checkpoint; start a new run without --resume");
        if resume && !checkpoint.exists() {
            return Err(missing()); // before creating anything
        }
        std::fs::create_dir_all(dir).map_err(|e| ferr(dir, format!("cannot create: {e}")))?;
        let run = RunFolder { dir: dir.to_path_buf(), _lock: lock(dir)? };
        // again under the lock: a run that held the folder may have changed it
        if resume && !checkpoint.exists() {
            return Err(missing());
        }
        if !resume && checkpoint.exists() {
            return Err(ferr(dir, "already holds a run; pass --resume to continue it, or choose another --out"));
        }
        sweep_temp_files(dir);
        std::fs::create_dir_all(run.samples()).map_err(|e| ferr(&run.samples(), format!("cannot create: {e}")))?;
        Ok(run)
    }

    fn checkpoint_in(dir: &Path) -> PathBuf {
        dir.join("checkpoint.safetensors")
    }

    pub fn checkpoint(&self) -> PathBuf {
        Self::checkpoint_in(&self.dir)
    }

    pub fn losses_csv(&self) -> PathBuf {
        self.dir.join("losses.csv")
    }

    pub fn samples(&self) -> PathBuf {
        self.dir.join("samples")
    }

    pub fn losses_png(&self) -> PathBuf {
        self.dir.join("losses.png")
    }

    /// The rows of `losses.csv`: (step, the terms of [`LOSS_COLUMNS`]).
    pub fn read_losses(&self) -> Result<Vec<(u64, Vec<f32>)>> {
        let path = self.losses_csv();
        let Some(text) = csv_log::read(&path)? else { return Ok(Vec::new()) };
        let mut rows = Vec::new();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate().skip(1) {
            // a last line without its newline was cut short (a full disk, a killed run): its
            // step came after the checkpoint's, which a resumed run drops anyway
            if i + 1 == lines.len() && !text.ends_with('\n') {
                break;
            }
            let mut cells = line.split(',');
            let bad = || ferr(&path, format!("line {} is not `{}`", i + 1, losses_header()));
            let step = cells.next().and_then(|s| s.parse().ok()).ok_or_else(bad)?;
            let mut vals: Vec<f32> = cells.map(|c| c.parse().map_err(|_| bad())).collect::<Result<_>>()?;
            if vals.len() != LOSS_COLUMNS.len() && !OLDER_LOSS_COLUMNS.contains(&vals.len()) {
                return Err(bad());
            }
            // files from before the later terms existed: those terms were 0
            vals.resize(LOSS_COLUMNS.len(), 0.0);
            rows.push((step, vals));
        }
        Ok(rows)
    }

    /// Keeps only the rows up to `step` (a resumed run continues from its checkpoint,
    /// not from steps taken after it), rewriting the file atomically.
    pub fn truncate_losses(&self, step: u64) -> Result<()> {
        let rows = self.read_losses()?.into_iter().filter(|r| r.0 <= step);
        csv_log::rewrite(&self.losses_csv(), &losses_header(), rows.map(|(s, v)| losses_line(s, &v)))
    }

    /// Starts `losses.csv` afresh: the header only.
    pub fn reset_losses(&self) -> Result<()> {
        csv_log::rewrite(&self.losses_csv(), &losses_header(), [])
    }

    /// Appends one row (writing the header first when the file is new).
    pub fn append_losses(&self, step: u64, l: &Losses) -> Result<()> {
        csv_log::append(&self.losses_csv(), &losses_header(), &losses_line(step, &l.values()))
    }

    /// Writes `samples/step-NNNNNN.png`: one row per image, a | g_ab(a) | g_ba(g_ab(a)) |
    /// b | g_ba(b) | g_ab(g_ba(b)), batch norm on running statistics.
    pub fn write_samples(&self, gan: &mut Gan, a: &Tensor, b: &Tensor, step: u64) -> Result<PathBuf> {
        let ab = infer::translate(&mut gan.g_ab, a.clone())?;
        let aba = infer::translate(&mut gan.g_ba, ab.clone())?;
        let ba = infer::translate(&mut gan.g_ba, b.clone())?;
        let bab = infer::translate(&mut gan.g_ab, ba.clone())?;
        let cols: Vec<Vec<f32>> =
            Tensor::to_vec_many(&[a, &ab, &aba, b, &ba, &bab])?.iter().map(|v| image_io::from_unit(v)).collect();
        let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
        let [n, c, h, w] = [a.shape()[0], a.shape()[1], a.shape()[2], a.shape()[3]];
        let grid = image_io::grid(&refs, n, c, h, w);
        let path = self.samples().join(format!("step-{step:06}.png"));
        image_io::save_png(&path, &grid, c, n * h, 6 * w)?;
        Ok(path)
    }
}
