//! Files written whole or not at all: each is written to a temp file beside it
//! (`.NAME.tmp-PID`, PID the writer's) and renamed over it only when complete, so a failed or
//! killed command never leaves a half-written file where the old one was. Temp files of
//! processes that are gone are swept by the next writer in the folder.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// What temp files are named: `.NAME.tmp-PID`.
const TEMP_MARK: &str = ".tmp-";

fn ferr(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.to_string() }
}

/// The folder `path` lies in (`.` for a bare file name).
pub fn parent_of(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."))
}

/// The temp file this process writes `path` through: `.NAME.tmp-PID` beside it.
pub fn temp_path(path: &Path) -> Result<PathBuf> {
    let name = path.file_name().ok_or_else(|| ferr(path, "not a file path; give a file name"))?.to_string_lossy();
    Ok(parent_of(path).join(format!(".{name}{TEMP_MARK}{}", std::process::id())))
}

/// The PID in the name of a temp file (`.NAME.tmp-PID`), if `file_name` is one.
pub fn temp_file_pid(file_name: &str) -> Option<u32> {
    let (stem, pid) = file_name.strip_prefix('.')?.rsplit_once(TEMP_MARK)?;
    if stem.is_empty() || pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    pid.parse().ok()
}

/// Whether process `pid` is gone: only a definite "no such process" says so (a process of
/// another user, or a zombie, is still there).
pub fn process_gone(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    if pid <= 0 {
        return false;
    }
    // SAFETY: signal 0 sends nothing; it only asks whether the process exists
    let r = unsafe { libc::kill(pid, 0) };
    r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Removes the temp files in `dir` whose process is gone: writes that never finished (a
/// killed command). Best effort: a file that cannot be removed stays, and a missing folder
/// has none.
pub fn sweep_temp_files(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name.to_str().and_then(temp_file_pid) else { continue };
        if entry.file_type().is_ok_and(|t| t.is_file()) && process_gone(pid) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// An output file being written: the bytes go to its temp file, which [`AtomicFile::commit`]
/// renames into place; dropped without a commit (an error, a panic), the temp file is removed
/// and the old file, if any, is left as it was.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<std::io::BufWriter<std::fs::File>>,
}

impl AtomicFile {
    /// Starts writing `path` (its folder must exist).
    pub fn create(path: &Path) -> Result<Self> {
        let tmp = temp_path(path)?;
        let file =
            std::fs::File::create(&tmp).map_err(|e| ferr(path, format!("creating a temp file beside it: {e}")))?;
        Ok(AtomicFile { path: path.to_path_buf(), tmp, file: Some(std::io::BufWriter::new(file)) })
    }

    /// The temp file the bytes go to until the commit (a reader may tail it).
    pub fn temp(&self) -> &Path {
        &self.tmp
    }

    /// The file the commit puts in place.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn writer(&mut self) -> std::io::Result<&mut std::io::BufWriter<std::fs::File>> {
        self.file.as_mut().ok_or_else(|| std::io::Error::other("the file was already committed"))
    }

    /// Renames the complete file into place, after flushing it, and `sync`: syncing it and
    /// its folder first (what must survive a power cut; frames and figures that a rerun
    /// remakes need not).
    pub fn commit_with(mut self, sync: bool) -> Result<()> {
        let io = |what: &str, e: std::io::Error| ferr(&self.path, format!("{what}: {e}"));
        let f = self.file.take().ok_or_else(|| ferr(&self.path, "already committed"))?;
        let f = f.into_inner().map_err(|e| io("writing", e.into_error()))?;
        if sync {
            f.sync_all().map_err(|e| io("syncing", e))?;
        }
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(|e| io("renaming the temp file into place", e))?;
        self.tmp = PathBuf::new(); // placed: nothing left to remove
        if sync {
            if let Ok(d) = std::fs::File::open(parent_of(&self.path)) {
                let _ = d.sync_all();
            }
        }
        Ok(())
    }

    /// [`AtomicFile::commit_with`] syncing.
    pub fn commit(self) -> Result<()> {
        self.commit_with(true)
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer()?.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.writer()?.flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            drop(self.file.take());
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `data` to `path` through its temp file, synced, then renamed over `path`. A write
/// that fails (a full disk) removes its temp file; one cut short by the process dying leaves
/// it for [`sweep_temp_files`].
pub fn write_atomic(path: &Path, data: &[u8]) -> Result<()> {
    write_with(path, data, true)
}

/// [`write_atomic`] without the syncs: for frames and figures, which a rerun remakes (still
/// never half-written where a reader looks).
pub fn replace(path: &Path, data: &[u8]) -> Result<()> {
    write_with(path, data, false)
}

fn write_with(path: &Path, data: &[u8], sync: bool) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(data).map_err(|e| ferr(path, format!("writing: {e}")))?;
    f.commit_with(sync)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temp_names_round_trip_and_others_are_not_temps() {
        let t = temp_path(Path::new("dir/map.safetensors")).unwrap();
        let name = t.file_name().unwrap().to_str().unwrap();
        assert_eq!(name, format!(".map.safetensors.tmp-{}", std::process::id()));
        assert_eq!(temp_file_pid(name), Some(std::process::id()));
        for other in ["map.safetensors", ".tmp-12", ".a.tmp-", ".a.tmp-1x", ".a.lock", "a.tmp-12"] {
            assert_eq!(temp_file_pid(other), None, "{other}");
        }
    }

    #[test]
    fn a_file_dropped_before_its_commit_leaves_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.csv");
        std::fs::write(&path, "old\n").unwrap();
        let mut f = AtomicFile::create(&path).unwrap();
        f.write_all(b"new\n").unwrap();
        f.flush().unwrap();
        assert_eq!(std::fs::read_to_string(f.temp()).unwrap(), "new\n");
        drop(f);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "the temp file was left");
        let mut f = AtomicFile::create(&path).unwrap();
        f.write_all(b"new\n").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }
}
