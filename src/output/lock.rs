//! One writer per output: an exclusive `flock` on a lock file, which the kernel drops when
//! the process ends, however it ends (kill -9 included), so no lock outlives its writer. The
//! holder writes its PID into the file, and a second writer is refused naming it.
//!
//! A folder's lock is its `.lock` (a run folder keeps it; an output folder's is removed when
//! done), a file's is `.NAME.lock` beside it, removed by its holder when done. A lock file
//! can thus be unlinked between another writer's open and its lock, so a lock counts only
//! once the path still names the locked file.

use crate::error::{Error, Result};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

/// The lock file's name in a run folder.
pub const FOLDER_LOCK: &str = ".lock";

/// A held lock, released when dropped.
pub struct Lock {
    path: PathBuf,
    /// The open lock file, which holds the lock.
    _file: std::fs::File,
    /// Whether the lock file goes when the lock does (every lock but a run folder's).
    remove: bool,
}

impl Drop for Lock {
    fn drop(&mut self) {
        if self.remove {
            // while still held: a writer waiting on this file sees it gone and locks anew
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn ferr(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.to_string() }
}

/// The lock of run folder `dir` (which exists): `dir/.lock`, kept; a folder another process
/// holds is [`Error::FolderInUse`].
pub fn folder(dir: &Path) -> Result<Lock> {
    in_folder(dir, false)
}

/// [`folder`] for an output folder (reports, frames): its `.lock` goes with the lock.
pub fn output_folder(dir: &Path) -> Result<Lock> {
    in_folder(dir, true)
}

fn in_folder(dir: &Path, remove: bool) -> Result<Lock> {
    take(&dir.join(FOLDER_LOCK), remove).map_err(|held| match held {
        Held::By(pid) => Error::FolderInUse { dir: dir.display().to_string(), pid },
        Held::Failed(e) => e,
    })
}

/// The lock of output file `path` (whose folder exists): `.NAME.lock` beside it; a file
/// another process writes is [`Error::OutputInUse`].
pub fn output(path: &Path) -> Result<Lock> {
    let name = path.file_name().ok_or_else(|| ferr(path, "not a file path; give a file name"))?.to_string_lossy();
    let lock = super::atomic::parent_of(path).join(format!(".{name}.lock"));
    take(&lock, true).map_err(|held| match held {
        Held::By(pid) => Error::OutputInUse { path: path.display().to_string(), pid },
        Held::Failed(e) => e,
    })
}

enum Held {
    /// Another process holds it (its PID, when it wrote one).
    By(Option<u32>),
    Failed(Error),
}

/// Takes the exclusive lock of the file `path` without waiting and writes this process's
/// PID into it.
fn take(path: &Path, remove: bool) -> std::result::Result<Lock, Held> {
    let failed = |msg: String| Held::Failed(ferr(path, msg));
    loop {
        let mut f =
            std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path).map_err(
                |e| failed(format!("cannot open the lock file: {e}; give an --out in a folder you can write")),
            )?;
        // SAFETY: flock only reads the descriptor, which `f` keeps open
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            match e.raw_os_error() {
                Some(libc::EINTR) => continue,
                Some(libc::EWOULDBLOCK) => return Err(Held::By(holder(&mut f))),
                _ => {
                    return Err(failed(format!(
                        "cannot lock ({e}); put --out on a file system that supports file locks"
                    )))
                }
            }
        }
        // the holder before us may have removed the file after our open: lock the new one
        let same = match (f.metadata(), std::fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        };
        if !same {
            continue;
        }
        let pid = format!("{}\n", std::process::id());
        f.set_len(0)
            .and_then(|_| f.rewind())
            .and_then(|_| f.write_all(pid.as_bytes()))
            .map_err(|e| failed(format!("cannot write the lock file: {e}")))?;
        return Ok(Lock { path: path.to_path_buf(), _file: f, remove });
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_naming_the_holder_and_the_file_goes_with_the_lock() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("matches.csv");
        let held = output(&out).unwrap();
        match output(&out) {
            Err(Error::OutputInUse { pid, .. }) => assert_eq!(pid, Some(std::process::id())),
            other => panic!("expected OutputInUse, got {:?}", other.err()),
        }
        drop(held);
        assert!(!dir.path().join(".matches.csv.lock").exists());
        drop(output(&out).unwrap());
    }
}
