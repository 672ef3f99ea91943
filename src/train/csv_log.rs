//! The run folder's CSV logs (`losses.csv`, `val.csv`): a header line, then one line per
//! row, appended as training goes and rewritten atomically when a resumed run cuts them
//! back to its checkpoint's step. What a row holds is the caller's.

use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

fn ferr(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::File { path: path.display().to_string(), msg: msg.to_string() }
}

/// The file's text, or None if it does not exist.
pub fn read(path: &Path) -> Result<Option<String>> {
    match std::fs::read_to_string(path) {
        Ok(t) => Ok(Some(t)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(ferr(path, format!("cannot read: {e}"))),
    }
}

/// Appends `line` (no newline), writing `header` first when the file is new.
pub fn append(path: &Path, header: &str, line: &str) -> Result<()> {
    let new = !path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| ferr(path, format!("cannot open: {e}")))?;
    let text = if new { format!("{header}\n{line}\n") } else { format!("{line}\n") };
    f.write_all(text.as_bytes()).map_err(|e| ferr(path, format!("cannot write: {e}")))
}

/// Replaces the file with `header` and `lines` (no newlines), atomically.
pub fn rewrite(path: &Path, header: &str, lines: impl IntoIterator<Item = String>) -> Result<()> {
    let mut text = format!("{header}\n");
    for l in lines {
        text += &l;
        text.push('\n');
    }
    crate::output::write_atomic(path, text.as_bytes())
}
