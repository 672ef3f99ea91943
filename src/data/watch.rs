//! A folder that grows while it is read (`loopgan match --follow`): a camera or a recorder
//! writes frames into it, and each poll returns the images that appeared since the last one,
//! in natural order of their names.
//!
//! A frame seen half-written does not decode yet: it is retried at later polls until its size
//! has stayed the same for [`SETTLE`], and only then is it an error (or skipped with
//! `skip_bad`), so a slow writer is waited for and a broken file is still reported.

use super::folder::{decode, list_images, natural_cmp, Channels, LoadOptions};
use super::Domain;
use crate::error::Result;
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
    /// Files that did not decode yet: their size and since when they have had it.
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

    /// The frames that appeared since the last poll and decode, in natural order of their
    /// names. An empty or missing folder gives none (the writer may not have started).
    pub fn poll(&mut self) -> Result<Vec<Arrival>> {
        if !self.dir.is_dir() {
            return Ok(Vec::new());
        }
        let mut files: Vec<PathBuf> = match list_images(&self.dir) {
            Ok(f) => f,
            Err(_) => return Ok(Vec::new()), // no images yet
        };
        files.retain(|f| !self.done.contains(f));
        files.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
        let [c, h, w] = self.shape;
        let channels = if c == 1 { Channels::Grey } else { Channels::Rgb };
        let opts = LoadOptions { channels, size: Some((w as u32, h as u32)), frames: None, skip_bad: self.skip_bad };
        let mut out = Vec::new();
        for path in files {
            let name = path.strip_prefix(&self.dir).unwrap_or(&path).to_string_lossy().into_owned();
            match decode(&path, &opts) {
                Ok((_, _, v)) => {
                    self.pending.remove(&path);
                    self.done.insert(path);
                    out.push(Arrival { name, frame: Domain::from_pixels(&v, self.shape)? });
                }
                Err(e) => {
                    let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                    let now = Instant::now();
                    let since = match self.pending.get(&path) {
                        Some(&(s, t)) if s == size => t,
                        _ => now,
                    };
                    if now.duration_since(since) < SETTLE {
                        self.pending.insert(path, (size, since));
                        // later frames wait for this one: the stream keeps the names' order
                        break;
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
        assert!(w.poll().unwrap().is_empty(), "f11 is not whole yet, and f12 comes after it");
        std::fs::write(d.join("f11.png"), &whole).unwrap();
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
        assert!(w.poll().unwrap().is_empty(), "waited for at first");
        std::thread::sleep(SETTLE + Duration::from_millis(100));
        let e = w.poll().err().expect("an error once it has kept its size").to_string();
        assert!(e.contains("a.png") && e.contains("--skip-bad"), "{e}");
        let mut s = Watch::new(d, [1, 4, 8], true);
        png(&d.join("b.png"), 1);
        assert!(s.poll().unwrap().is_empty());
        std::thread::sleep(SETTLE + Duration::from_millis(100));
        let got = s.poll().unwrap();
        assert_eq!(got.iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), ["b.png"]);
        assert_eq!(s.skipped, ["a.png"]);
    }
}
