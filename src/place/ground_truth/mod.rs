//! Ground truth for folders that are not frame-aligned (VPR datasets: `ref/` and `query/`
//! of different lengths): a CSV of each query's correct references or a numpy file
//! (`npy.rs`: VPR-Bench's, an index or a boolean matrix) (`--ground-truth`), or
//! positions of every frame with a radius (`--positions-query`, `--positions-reference`,
//! `--radius`). Files are named by their path relative to the folder (`s1/q001.png` in a
//! folder of sections), by file name where only one section holds that name, or by 0-based
//! index among the folder's images (natural order, the whole folder); lines about frames
//! outside `--frames` (or skipped as unreadable) are ignored.
//!
//! **Convention** (VPR-Bench): a query with no correct reference can never be matched: its
//! accepted match is a false positive, and recall's denominator counts only the queries
//! that have a correct reference ([`super::metrics::evaluate`]).

mod npy;
mod pickle;

use crate::data;
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Where the ground truth comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// `query,references…` per line.
    Csv(PathBuf),
    /// A numpy `.npy` file (`npy.rs`: VPR-Bench's object array, an index or a boolean matrix).
    Npy(PathBuf),
    /// `file,x,y` per line for each folder; correct within Euclidean distance ≤ `radius`.
    Positions { query: PathBuf, reference: PathBuf, radius: f64 },
}

impl Source {
    /// The file `--ground-truth` names: numpy for a `.npy` file, else a CSV (a `.npz` archive
    /// is refused: it holds several arrays).
    pub fn file(path: PathBuf) -> Result<Source> {
        let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("npy") => Ok(Source::Npy(path)),
            Some("npz") => Err(Error::File {
                path: path.display().to_string(),
                msg: "a .npz archive holds several arrays; save the ground truth alone with numpy.save \
                      (`np.save('gt.npy', np.load('gt.npz')['NAME'])`) or as a CSV"
                    .into(),
            }),
            _ => Ok(Source::Csv(path)),
        }
    }

    /// The same files by their canonical paths (where they resolve), so that one file spelt
    /// two ways compares equal.
    pub fn canonical(&self) -> Source {
        let c = |p: &PathBuf| std::fs::canonicalize(p).unwrap_or_else(|_| p.clone());
        match self {
            Source::Csv(p) => Source::Csv(c(p)),
            Source::Npy(p) => Source::Npy(c(p)),
            Source::Positions { query, reference, radius } => {
                Source::Positions { query: c(query), reference: c(reference), radius: *radius }
            }
        }
    }

    /// The files, as the report's setting line names them.
    pub fn describe(&self) -> String {
        match self {
            Source::Csv(p) | Source::Npy(p) => format!("ground truth `{}`", p.display()),
            Source::Positions { query, reference, radius } => format!(
                "ground truth from positions `{}` and `{}` within radius {radius}",
                query.display(),
                reference.display()
            ),
        }
    }
}

/// Each loaded query's correct references (indices among the loaded frames, sorted).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GroundTruth {
    sets: Vec<Vec<usize>>,
}

/// A folder's images: names of the whole listing and where each loaded one sits.
///
/// A frame is named by its path relative to the folder (`s1/q001.png` in a folder of
/// sections, as reports name it) or, where no other section holds a file of that name, by
/// its file name alone (`q001.png`); a file name that several sections hold is refused,
/// naming two of them.
struct Folder<'a> {
    dir: &'a Path,
    /// Relative paths, in listing order.
    listing: Vec<String>,
    by_name: HashMap<String, usize>,
    /// File name → the listing indices of the frames with that name (several across sections).
    by_file_name: HashMap<String, Vec<usize>>,
    /// Listing index → loaded index.
    loaded: HashMap<usize, usize>,
}

impl<'a> Folder<'a> {
    fn new(dir: &'a Path, loaded_names: &[String]) -> Result<Self> {
        let paths = data::list_images(dir)?;
        // relative to the folder, as the loader names frames
        let listing: Vec<String> =
            paths.iter().map(|p| p.strip_prefix(dir).unwrap_or(p).to_string_lossy().into_owned()).collect();
        let by_name: HashMap<String, usize> = listing.iter().enumerate().map(|(i, n)| (n.clone(), i)).collect();
        let mut by_file_name: HashMap<String, Vec<usize>> = HashMap::new();
        for (i, p) in paths.iter().enumerate() {
            let file = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            by_file_name.entry(file).or_default().push(i);
        }
        let loaded = loaded_names.iter().enumerate().filter_map(|(li, n)| by_name.get(n).map(|&i| (i, li))).collect();
        Ok(Folder { dir, listing, by_name, by_file_name, loaded })
    }

    /// Whether `tok` names a frame (by relative path or by a file name of one frame).
    fn names(&self, tok: &str) -> bool {
        self.by_name.contains_key(tok) || self.by_file_name.get(tok).is_some_and(|v| v.len() == 1)
    }

    /// Listing index of `tok` (a relative path, a file name or a 0-based index).
    fn resolve(&self, tok: &str, file: &Path, at: &At, role: &str) -> Result<usize> {
        if let Some(&i) = self.by_name.get(tok) {
            return Ok(i);
        }
        let err = |msg: String| Error::File { path: file.display().to_string(), msg: format!("{at}: {msg}") };
        match self.by_file_name.get(tok).map(Vec::as_slice) {
            Some(&[i]) => return Ok(i),
            Some(&[a, b, ..]) => {
                return Err(err(format!(
                    "{role} `{tok}` names more than one image of {}: `{}` and `{}`; give the path relative to \
                     that folder (`{}`)",
                    self.dir.display(),
                    self.listing[a],
                    self.listing[b],
                    self.listing[a]
                )))
            }
            _ => {}
        }
        match tok.parse::<usize>() {
            Ok(i) if i < self.listing.len() => Ok(i),
            Ok(i) => Err(err(format!(
                "{role} index {i} is out of range: {} holds {} images (indices 0 to {}); give an index below {}",
                self.dir.display(),
                self.listing.len(),
                self.listing.len().saturating_sub(1),
                self.listing.len()
            ))),
            Err(_) => Err(err(format!(
                "{role} `{tok}` is no image of {}; give a file name of that folder (e.g. `{}`, its path \
                 relative to the folder) or a 0-based index",
                self.dir.display(),
                self.listing.first().map(String::as_str).unwrap_or("?")
            ))),
        }
    }
}

/// Where in a file a row is: a CSV's 1-based line or a numpy file's 0-based row.
enum At {
    Line(usize),
    Row(usize),
}

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            At::Line(l) => write!(f, "line {l}"),
            At::Row(r) => write!(f, "row {r}"),
        }
    }
}

/// The non-empty, non-comment lines of `path` as (1-based line number, trimmed fields); a
/// UTF-8 byte-order mark at the start (as spreadsheet programs write) is not part of the
/// first field.
fn csv_lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::File {
        path: path.display().to_string(),
        msg: if e.kind() == std::io::ErrorKind::InvalidData {
            "not a text file; give a CSV (UTF-8), or name a numpy file with its .npy extension".into()
        } else {
            format!("reading the file: {e}")
        },
    })?;
    Ok(text
        .strip_prefix('\u{feff}')
        .unwrap_or(&text)
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split(',').map(|f| f.trim().to_string()).collect()))
        .collect())
}

impl GroundTruth {
    /// From per-query sets directly (indices among the loaded frames).
    pub fn from_sets(mut sets: Vec<Vec<usize>>) -> Self {
        for s in &mut sets {
            s.sort_unstable();
            s.dedup();
        }
        GroundTruth { sets }
    }

    /// Whether reference `reference` is a correct match of query `query` (loaded indices).
    pub fn correct(&self, query: usize, reference: usize) -> bool {
        self.sets.get(query).is_some_and(|s| s.binary_search(&reference).is_ok())
    }

    /// Query `query`'s correct references.
    pub fn references_of(&self, query: usize) -> &[usize] {
        self.sets.get(query).map(Vec::as_slice).unwrap_or(&[])
    }

    /// Queries it covers (the loaded queries).
    pub fn queries(&self) -> usize {
        self.sets.len()
    }

    /// Queries with at least one correct reference (recall's denominator).
    pub fn matchable(&self) -> usize {
        self.sets.iter().filter(|s| !s.is_empty()).count()
    }

    /// Loads `source` for the loaded frames `query_names` of `query_dir` and `reference_names`
    /// of `reference_dir`.
    pub fn load(
        source: &Source,
        query_dir: &Path,
        query_names: &[String],
        reference_dir: &Path,
        reference_names: &[String],
    ) -> Result<Self> {
        let q = Folder::new(query_dir, query_names)?;
        let r = Folder::new(reference_dir, reference_names)?;
        match source {
            Source::Csv(path) => Self::from_csv(path, &q, query_names, &r),
            Source::Npy(path) => Self::from_npy(path, &q, query_names, &r),
            Source::Positions { query, reference, radius } => {
                check_radius(*radius)?;
                let qp = positions(query, &q, query_names)?;
                let rp = positions(reference, &r, reference_names)?;
                let sets = qp
                    .iter()
                    .map(|a| {
                        (0..rp.len())
                            .filter(|&j| ((a.0 - rp[j].0).powi(2) + (a.1 - rp[j].1).powi(2)).sqrt() <= *radius)
                            .collect()
                    })
                    .collect();
                Ok(GroundTruth { sets })
            }
        }
    }

    fn from_csv(path: &Path, q: &Folder, query_names: &[String], r: &Folder) -> Result<Self> {
        let mut lines = csv_lines(path)?;
        if lines.first().is_some_and(|(_, fields)| is_header(fields, q, r)) {
            lines.remove(0);
        }
        let rows = lines.into_iter().map(|(line, mut fields)| {
            let query = fields.remove(0);
            (At::Line(line), query, fields.into_iter().filter(|t| !t.is_empty()).collect())
        });
        Self::from_rows(
            path,
            rows,
            q,
            query_names,
            r,
            "line",
            "add one (`{q},` alone when it has no correct reference)",
        )
    }

    fn from_npy(path: &Path, q: &Folder, query_names: &[String], r: &Folder) -> Result<Self> {
        let rows = npy::rows(path, q.listing.len(), r.listing.len())?;
        let rows = rows.into_iter().enumerate().map(|(i, (query, refs))| {
            (At::Row(i), query.to_string(), refs.into_iter().map(|x| x.to_string()).collect())
        });
        Self::from_rows(
            path,
            rows,
            q,
            query_names,
            r,
            "row",
            "add one (with an empty list when it has no correct reference)",
        )
    }

    /// The sets of `rows` (where, query token, reference tokens): each query listed once, every
    /// loaded query listed; `fix` tells how to add a missing one (`{q}` is its name).
    fn from_rows(
        path: &Path,
        rows: impl Iterator<Item = (At, String, Vec<String>)>,
        q: &Folder,
        query_names: &[String],
        r: &Folder,
        unit: &str,
        fix: &str,
    ) -> Result<Self> {
        let mut sets: Vec<Option<Vec<usize>>> = vec![None; query_names.len()];
        let mut seen: HashMap<usize, At> = HashMap::new();
        for (at, query, refs) in rows {
            let qi = q.resolve(&query, path, &at, "query")?;
            if let Some(first) = seen.get(&qi) {
                return Err(Error::File {
                    path: path.display().to_string(),
                    msg: format!(
                        "{at}: query `{}` is listed twice (first on {first}); give each query one {unit} \
                         listing all its correct references",
                        q.listing[qi]
                    ),
                });
            }
            let at = seen.entry(qi).or_insert(at);
            let mut found = Vec::new();
            for tok in &refs {
                let ri = r.resolve(tok, path, at, "reference")?;
                if let Some(&l) = r.loaded.get(&ri) {
                    found.push(l);
                }
            }
            if let Some(&l) = q.loaded.get(&qi) {
                found.sort_unstable();
                found.dedup();
                sets[l] = Some(found);
            }
        }
        let sets = sets
            .into_iter()
            .enumerate()
            .map(|(i, s)| {
                s.ok_or_else(|| Error::File {
                    path: path.display().to_string(),
                    msg: format!(
                        "query `{}` of {} has no {unit}; {}",
                        query_names[i],
                        q.dir.display(),
                        fix.replace("{q}", &query_names[i])
                    ),
                })
            })
            .collect::<Result<_>>()?;
        Ok(GroundTruth { sets })
    }
}

/// Whether a CSV's first line `fields` is a header (`query,references`): none of its fields
/// names a frame, is a number or looks like a file name (holds a `.` or a `/`). A first line
/// with a misspelt name (`q001.pnx,`) is thus read as a row, and its name reported.
fn is_header(fields: &[String], q: &Folder, r: &Folder) -> bool {
    fields.iter().enumerate().all(|(i, f)| {
        let frame = if i == 0 { q.names(f) } else { r.names(f) };
        !frame && f.parse::<f64>().is_err() && !f.contains(['.', '/'])
    })
}

/// `--radius` must be a finite distance ≥ 0.
pub fn check_radius(radius: f64) -> Result<()> {
    if !radius.is_finite() || radius < 0.0 {
        return Err(Error::Invalid(format!(
            "--radius {radius}: give a finite distance ≥ 0, in the units of the positions files"
        )));
    }
    Ok(())
}

/// The (x, y) of each loaded frame `names` of folder `f` from `file,x,y` lines of `path`.
fn positions(path: &Path, f: &Folder, names: &[String]) -> Result<Vec<(f64, f64)>> {
    let err = |line: usize, msg: String| Error::File {
        path: path.display().to_string(),
        msg: format!("{}: {msg}", At::Line(line)),
    };
    let mut at: Vec<Option<(f64, f64)>> = vec![None; names.len()];
    let mut seen: HashMap<usize, usize> = HashMap::new();
    for (k, (line, fields)) in csv_lines(path)?.into_iter().enumerate() {
        let numeric = |s: &String| s.parse::<f64>().is_ok();
        if k == 0 && fields.len() >= 3 && !numeric(&fields[1]) && !numeric(&fields[2]) && !f.names(&fields[0]) {
            continue; // a header
        }
        if fields.len() != 3 {
            return Err(err(line, format!("{} fields; give `file,x,y`", fields.len())));
        }
        let i = f.resolve(&fields[0], path, &At::Line(line), "file")?;
        let coord = |s: &str, axis: &str| -> Result<f64> {
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => {
                    Err(err(line, format!("{axis} `{s}` is not a finite number; give `file,x,y` with numeric x and y")))
                }
            }
        };
        let p = (coord(&fields[1], "x")?, coord(&fields[2], "y")?);
        if let Some(first) = seen.insert(i, line) {
            return Err(err(
                line,
                format!("`{}` is listed twice (first on line {first}); give one position per frame", f.listing[i]),
            ));
        }
        if let Some(&l) = f.loaded.get(&i) {
            at[l] = Some(p);
        }
    }
    at.into_iter()
        .enumerate()
        .map(|(i, p)| {
            p.ok_or_else(|| Error::File {
                path: path.display().to_string(),
                msg: format!(
                    "frame `{}` of {} has no position; add a line `{},x,y`",
                    names[i],
                    f.dir.display(),
                    names[i]
                ),
            })
        })
        .collect()
}
