//! What every command writes, under one rule: an output is refused when it is, or lies
//! inside, one of the command's inputs (files compared by device and inode, so a hard link
//! or a symlink is caught; folders by canonical path), before any work; it is held by a lock
//! while it is written, so a second writer is refused naming the first's PID ([`lock`]); and
//! each file is written to a temp file beside it and renamed into place only when complete,
//! stale temp files of dead writers swept ([`atomic`]).

pub mod atomic;
pub mod lock;

use crate::error::{Error, Result};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

pub use atomic::{write_atomic, AtomicFile};

/// One output of a command: its flag, its path and what is written there.
#[derive(Clone, Copy, Debug)]
pub enum Output<'a> {
    /// A file (a CSV, a map): locked beside it, temp files swept in its folder.
    File(&'a str, &'a Path),
    /// A folder of files (reports, frames): created and locked by its `.lock` (removed when
    /// done), temp files swept in it; a folder the command created and left empty goes.
    Folder(&'a str, &'a Path),
    /// A training run's folder, which locks and sweeps itself when opened
    /// (`train::run::RunFolder`): checked against the inputs only.
    RunFolder(&'a str, &'a Path),
}

impl<'a> Output<'a> {
    fn parts(self) -> (&'a str, &'a Path) {
        match self {
            Output::File(f, p) | Output::Folder(f, p) | Output::RunFolder(f, p) => (f, p),
        }
    }
}

/// A command's outputs, checked and held until dropped.
#[must_use = "the outputs are held only while the claim lives"]
pub struct Claim {
    locks: Vec<lock::Lock>,
    /// Output folders this claim created, deepest first: removed at the end if nothing was
    /// written there.
    created: Vec<PathBuf>,
}

impl Drop for Claim {
    fn drop(&mut self) {
        self.locks.clear();
        for dir in &self.created {
            let _ = std::fs::remove_dir(dir); // only when empty
        }
    }
}

/// Checks every output against every input (flag, path) and takes the outputs' locks; see
/// the module doc. Inputs that do not exist are left to the command to report.
pub fn claim(outputs: &[Output], inputs: &[(&str, &Path)]) -> Result<Claim> {
    for o in outputs {
        let (flag, path) = o.parts();
        refuse_inside(flag, path, inputs)?;
    }
    let mut claim = Claim { locks: Vec::new(), created: Vec::new() };
    for o in outputs {
        match *o {
            Output::File(flag, path) => {
                if path.is_dir() {
                    return Err(Error::Invalid(format!(
                        "{flag} {} is a folder; give the path of a file to write",
                        path.display()
                    )));
                }
                // a device or a pipe would be replaced by a regular file when the temp file is
                // renamed over it (`/dev/null` as root): only regular files are written
                if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
                    return Err(Error::Invalid(format!(
                        "{flag} {} is not a regular file (a device, a pipe or a socket), which loopgan \
                         would replace; give the path of a file to write",
                        path.display()
                    )));
                }
                let dir = atomic::parent_of(path);
                if !dir.is_dir() {
                    return Err(Error::Invalid(format!(
                        "{flag} {}: the folder {} does not exist; create it or give another {flag}",
                        path.display(),
                        dir.display()
                    )));
                }
                claim.locks.push(lock::output(path)?);
                atomic::sweep_temp_files(dir);
            }
            Output::Folder(flag, path) => {
                // the folders this makes, deepest first, to remove if they stay empty
                let made: Vec<PathBuf> = path
                    .ancestors()
                    .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
                    .map(Path::to_path_buf)
                    .collect();
                std::fs::create_dir_all(path).map_err(|e| Error::File {
                    path: path.display().to_string(),
                    msg: format!("cannot create the folder {flag}: {e}; give another {flag}"),
                })?;
                claim.created.extend(made);
                claim.locks.push(lock::output_folder(path)?);
                atomic::sweep_temp_files(path);
            }
            Output::RunFolder(..) => {}
        }
    }
    Ok(claim)
}

/// `path` made absolute with symlinks resolved, also when it (or folders above it) does
/// not exist yet: the nearest existing folder above it, canonical, with the rest appended.
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(c) = path.canonicalize() {
        return Some(c);
    }
    let mut rest = Vec::new();
    let mut at = path;
    loop {
        rest.push(at.file_name()?);
        at = at.parent()?;
        let dir = if at.as_os_str().is_empty() { Path::new(".") } else { at };
        if let Ok(c) = dir.canonicalize() {
            return Some(rest.iter().rev().fold(c, |p, n| p.join(n)));
        }
    }
}

/// Refuses output `path` (given as `flag`) when it is, or lies inside, one of `inputs`.
fn refuse_inside(flag: &str, path: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    let Some(out) = resolved(path) else { return Ok(()) };
    let out_meta = std::fs::metadata(path).ok();
    for &(input_flag, input) in inputs {
        let Ok(meta) = std::fs::metadata(input) else { continue };
        let Ok(canon) = input.canonicalize() else { continue };
        let how = if meta.is_dir() {
            if out == canon {
                "is the folder of"
            } else if out.starts_with(&canon) {
                "lies inside"
            } else {
                continue;
            }
        } else if out == canon || out_meta.as_ref().is_some_and(|m| m.dev() == meta.dev() && m.ino() == meta.ino()) {
            "is the same file as"
        } else {
            continue;
        };
        return Err(Error::Invalid(format!(
            "{flag} {} {how} {input_flag} {}: writing it would destroy the input; give another {flag}, outside {}",
            path.display(),
            input.display(),
            input.display()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_in_or_linked_to_inputs_are_refused_and_others_pass() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::create_dir_all(d.join("frames/sub")).unwrap();
        std::fs::write(d.join("map"), "m").unwrap();
        std::fs::hard_link(d.join("map"), d.join("link")).unwrap();
        std::os::unix::fs::symlink(d.join("frames"), d.join("alias")).unwrap();
        let inputs = [("--map", &*d.join("map")), ("--query", &*d.join("frames"))];
        let refused = |p: PathBuf| refuse_inside("--out", &p, &inputs).err().map(|e| e.to_string());
        for (p, how) in [
            (d.join("link"), "is the same file as --map"),
            (d.join("map"), "is the same file as --map"),
            (d.join("frames"), "is the folder of --query"),
            (d.join("frames/x.csv"), "lies inside --query"),
            (d.join("frames/new/deeper/x.csv"), "lies inside --query"),
            (d.join("alias/sub/x.csv"), "lies inside --query"),
            (d.join("frames/sub/../x.csv"), "lies inside --query"),
        ] {
            let e = refused(p.clone()).unwrap_or_else(|| panic!("{} was not refused", p.display()));
            assert!(e.contains(how) && e.contains("give another --out"), "{e}");
        }
        for p in [d.join("out.csv"), d.join("framesx/x.csv"), d.join("new/x.csv")] {
            assert_eq!(refused(p.clone()), None, "{}", p.display());
        }
    }

    #[test]
    fn a_claimed_folder_is_held_and_goes_when_left_empty() {
        let dir = tempfile::tempdir().unwrap();
        let (reports, file) = (dir.path().join("new/reports"), dir.path().join("m.csv"));
        let outs = [Output::Folder("--out", &reports), Output::File("--map", &file)];
        let held = claim(&outs, &[]).unwrap();
        assert!(reports.join(lock::FOLDER_LOCK).exists() && dir.path().join(".m.csv.lock").exists());
        let pid = Some(std::process::id());
        match claim(&outs[..1], &[]) {
            Err(Error::FolderInUse { pid: p, .. }) => assert_eq!(p, pid),
            other => panic!("expected FolderInUse, got {:?}", other.err()),
        }
        match claim(&outs[1..], &[]) {
            Err(Error::OutputInUse { pid: p, .. }) => assert_eq!(p, pid),
            other => panic!("expected OutputInUse, got {:?}", other.err()),
        }
        drop(held);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "the empty folder or a lock file was left");
    }
}
