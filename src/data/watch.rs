//! A folder that grows while it is read (`loopgan match --follow`): a camera or a recorder
//! writes frames into it, and each poll returns the images that appeared since the last one,
//! in natural order of their names.
//!
//! A file is read only once two polls in a row have seen it at the same size (a writer may
//! pause part way through a file). One that then does not
//! decode is retried until its size has stayed the same for [`SETTLE`], and only then is it an
//! error (or skipped with `skip_bad`): a slow writer is waited for, a broken file reported.
//! Frames are matched in the order they arrive; a writer that adds a file with an earlier
//! name than one already read gets it matched later, out of name order.

use super::folder::{decode, find_images, natural_cmp, Channels, LoadOptions};
use super::Domain;
use crate::error::{Error, Result};
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How long a file that does not decode must keep its size before it counts as broken.
pub const SETTLE: Duration = Duration::from_secs(2);

/// The frames of a growing folder, each returned once.
pub struct Watch {
    dir: PathBuf,
    shape: [usize; 3],
    skip_bad: bool,
    done: HashSet<PathBuf>,
    /// Files not read yet: their size at the last poll and since when they have had it.
    pending: HashMap<PathBuf, (u64, Instant)>,
    /// Files skipped as unreadable (`skip_bad`).
    pub skipped: Vec<String>,
}

/// A frame that appeared: its name (relative to the folder) and its values `[1, C, H, W]` in [−1, 1].
pub struct Arrival {
    pub name: String,
    pub frame: Domain,
}

impl Watch {
    /// Watches `dir`, loading frames at image shape `[C, H, W]` (a model's).
    pub fn new(dir: &Path, shape: [usize; 3], skip_bad: bool) -> Self {
        Watch {
            dir: dir.to_path_buf(),
            shape,
            skip_bad,
            done: HashSet::new(),
            pending: HashMap::new(),
            skipped: Vec::new(),
        }
    }

    /// How many files the last poll saw but has not read yet (still settling, or not
    /// decoding yet): frames on their way.
    pub fn waiting(&self) -> usize {
        self.pending.len()
    }

    /// The frames that appeared since the last poll and decode, in natural order of their
    /// names. An empty or missing folder gives none (the writer may not have started).
    pub fn poll(&mut self) -> Result<Vec<Arrival>> {
        let err = |msg: String| Error::File { path: self.dir.display().to_string(), msg };
        match std::fs::metadata(&self.dir) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(err(format!("cannot read the folder: {e}"))),
            Ok(m) if !m.is_dir() => return Err(err("is a file; give the folder the frames are written into".into())),
            Ok(_) => {}
        }
        std::fs::read_dir(&self.dir).map_err(|e| err(format!("cannot read the folder: {e}")))?;
        // a readable folder with no images yet gives none; a symlink loop or a name that is
        // not UTF-8 is an error, as when the folder is read whole
        let mut files: Vec<PathBuf> = find_images(&self.dir)?;
        files.retain(|f| !self.done.contains(f));
        // a file that went away before it was read is no longer on its way
        let listed: HashSet<&PathBuf> = files.iter().collect();
        self.pending.retain(|p, _| listed.contains(p));
        files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
        let [c, h, w] = self.shape;
        let channels = if c == 1 { Channels::Grey } else { Channels::Rgb };
        let opts = LoadOptions { channels, size: Some((w as u32, h as u32)), frames: None, skip_bad: self.skip_bad };
        let mut out = Vec::new();
        // once a file must wait, the later ones wait too (their sizes still noted), so the
        // stream keeps the names' order
        let mut blocked = false;
        for path in files {
            let name = path.strip_prefix(&self.dir).unwrap_or(&path).to_string_lossy().into_owned();
            let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            let now = Instant::now();
            let since = match self.pending.get(&path) {
                Some(&(s, t)) if s == size => Some(t),
                _ => None,
            };
            let Some(since) = since else {
                // first seen at this size: read at the next poll if it stays so
                self.pending.insert(path, (size, now));
                blocked = true;
                continue;
            };
            if blocked {
                continue;
            }
            match decode(&path, &opts) {
                Ok((_, _, v)) => {
                    self.pending.remove(&path);
                    self.done.insert(path);
                    out.push(Arrival { name, frame: Domain::from_pixels(&v, self.shape)? });
                }
                Err(e) => {
                    if now.duration_since(since) < SETTLE {
                        blocked = true;
                        continue;
                    }
                    self.pending.remove(&path);
                    if !self.skip_bad {
                        return Err(e);
                    }
                    self.done.insert(path);
                    self.skipped.push(name);
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(path: &Path, v: u8) {
        image::GrayImage::from_pixel(8, 4, image::Luma([v])).save(path).unwrap();
    }

    #[test]
    fn each_frame_comes_once_in_name_order_and_a_half_written_one_is_waited_for() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path().join("stream");
        let mut w = Watch::new(&d, [1, 4, 8], false);
        assert!(w.poll().unwrap().is_empty(), "no folder yet: nothing, no error");
        std::fs::create_dir_all(&d).unwrap();
        assert!(w.poll().unwrap().is_empty());
        png(&d.join("f10.png"), 10);
        png(&d.join("f2.png"), 200);
        assert!(w.poll().unwrap().is_empty(), "first seen: read once a second poll finds the same size");
        let got: Vec<String> = w.poll().unwrap().into_iter().map(|a| a.name).collect();
        assert_eq!(got, ["f2.png", "f10.png"], "natural order");
        assert!(w.poll().unwrap().is_empty(), "each frame once");
        // a frame cut off mid-write, then a later one: both wait until it is whole
        let whole = {
            png(&tmp.path().join("x.png"), 90);
            std::fs::read(tmp.path().join("x.png")).unwrap()
        };
        std::fs::write(d.join("f11.png"), &whole[..whole.len() / 2]).unwrap();
        png(&d.join("f12.png"), 50);
        assert!(w.poll().unwrap().is_empty(), "first seen");
        assert!(w.poll().unwrap().is_empty(), "f11 does not decode yet, and f12 comes after it");
        std::fs::write(d.join("f11.png"), &whole).unwrap();
        assert!(w.poll().unwrap().is_empty(), "f11 grew: seen at its new size once");
        let got = w.poll().unwrap();
        assert_eq!(got.iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), ["f11.png", "f12.png"]);
        // values in [−1, 1]: 90 → 90/127.5 − 1
        assert!((got[0].frame.data[0] - (90.0 / 127.5 - 1.0)).abs() < 1e-6, "{}", got[0].frame.data[0]);
    }

    #[test]
    fn a_file_that_never_decodes_is_an_error_after_it_settles_or_skipped() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        std::fs::write(d.join("a.png"), b"not a png").unwrap();
        let mut w = Watch::new(d, [1, 4, 8], false);
        assert!(w.poll().unwrap().is_empty(), "first seen");
        assert!(w.poll().unwrap().is_empty(), "waited for at first");
        std::thread::sleep(SETTLE + Duration::from_millis(100));
        let e = w.poll().err().expect("an error once it has kept its size").to_string();
        assert!(e.contains("a.png") && e.contains("--skip-bad"), "{e}");
        let mut s = Watch::new(d, [1, 4, 8], true);
        png(&d.join("b.png"), 1);
        assert!(s.poll().unwrap().is_empty() && s.poll().unwrap().is_empty());
        std::thread::sleep(SETTLE + Duration::from_millis(100));
        let got = s.poll().unwrap();
        assert_eq!(got.iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), ["b.png"]);
        assert_eq!(s.skipped, ["a.png"]);
        // a file where the folder should be is an error, not a wait
        let e = Watch::new(&d.join("a.png"), [1, 4, 8], false).poll().err().expect("a file").to_string();
        assert!(e.contains("is a file"), "{e}");
    }

    #[test]
    fn a_truncated_jpeg_is_not_read_while_it_grows() {
        let tmp = tempfile::tempdir().unwrap();
        let d = tmp.path();
        let mut bytes = Vec::new();
        image::GrayImage::from_fn(64, 32, |x, y| image::Luma([(x * 4 + y) as u8]))
            .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Jpeg)
            .unwrap();
        let mut w = Watch::new(d, [1, 32, 64], false);
        // the writer is part way through at each poll
        for part in [bytes.len() / 3, 2 * bytes.len() / 3] {
            std::fs::write(d.join("f.jpg"), &bytes[..part]).unwrap();
            assert!(w.poll().unwrap().is_empty(), "{part} of {} bytes: still growing", bytes.len());
        }
        std::fs::write(d.join("f.jpg"), &bytes).unwrap();
        assert!(w.poll().unwrap().is_empty());
        let got = w.poll().unwrap();
        let whole = crate::data::domain::load(d, [1, 32, 64], None, false).unwrap().0;
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].frame.data, whole.data, "the whole file's values");
    }
}
