//! Online place recognition against a [`Map`]: a stream of query descriptors, one frame at
//! a time, each matched when it arrives from that frame and the frames before it alone
//! (`loopgan match`). A robot cannot see its future frames, so nothing here
//! reads one: [`Online::push`] takes frame t and answers for frame t.
//!
//! - **Single frame** (`seq` 1): the cosine distance of the frame's descriptor to every
//!   reference (`1 − q·r` on unit rows, one pass over the map); the best reference is the
//!   nearest, and the confidence is `1 − best / second`, `second` the nearest distance
//!   outside ± `window` references of the best (SeqSLAM's score on single-frame distances;
//!   0 when `second` is 0). A window that can leave no reference outside it (a map of fewer
//!   than 2·window + 2 references) is refused by [`Online::new`]: such a confidence cannot be
//!   computed, and reading it as 1 would report a closure for want of a competitor.
//! - **Sequences** (`seq` n > 1): the distance columns of the current and the n − 1 previous
//!   frames (fewer at the start of the stream), each contrast-enhanced along the reference
//!   axis as SeqSLAM does ([`seqslam::enhance_column`], R = 10; `enhance` off: as they are),
//!   searched by SeqSLAM's trajectory search ([`seqslam::search`], velocities 0.8–1.2)
//!   whose trajectories *end* at the current frame: where OpenSeqSLAM centres the window on
//!   the query, this one only looks back. The match is the reference the cheapest trajectory
//!   reaches at the current frame, and the confidence `1 − best / second` over trajectory
//!   costs, `second` the cheapest start outside ± `window` of the best (the starts of the
//!   slowest trajectories of `seq` frames, 2·window + 2 of them at least). The enhanced values
//!   are z-scores over 11 references, which are ≥ −10/√11; each trajectory's cost is taken
//!   with 10/√11 added per cell (OpenSeqSLAM shifts by the matrix's minimum, which needs every
//!   query first), so costs are ≥ 0 and their ratio keeps its meaning.
//! - **Projected maps** (`loopgan index --dims K`): the pass over the map is in the K
//!   principal directions of the references, `1 − (Pq)·(Pr)`, over the projected rows held in
//!   bfloat16 ([`Bf16Rows`]); single-frame matches then re-rank the [`Options::rerank`]
//!   nearest on the full descriptors, so the best match, its distance and the second-best are
//!   exact whenever they are among them; sequences sum the projected distances. Every reported
//!   `distance` is the full descriptors' cosine distance between the frame and its match.
//!
//! Every frame costs one pass over the map's rows (O(N·K)), plus for sequences one
//! enhancement and one trajectory search over N references (O(N·n)): `benches/match.rs`.

use super::distance::TopK;
use super::map::Map;
use super::seqslam::{self, confidence, Params};
use super::Descriptors;
use crate::cpu;
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::collections::VecDeque;

/// How a stream is matched.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// Frames per sequence: the current one and the `seq − 1` before it (1: single frames).
    pub seq: usize,
    /// The confidence compares the best with the best outside ± this many references.
    pub window: usize,
    /// SeqSLAM's contrast enhancement of each distance column before the trajectory search.
    pub enhance: bool,
    /// On a projected map, this many nearest references by projected distance are re-ranked on
    /// the full descriptors (single frames; 0: none, the projected distances decide).
    pub rerank: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options { seq: 1, window: 5, enhance: true, rerank: 64 }
    }
}

/// SeqSLAM's contrast-enhancement window (R).
pub const ENHANCE_WINDOW: usize = 10;

/// One query frame's answer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameMatch {
    /// The matched reference (its row in the map).
    pub reference: usize,
    /// The full descriptors' cosine distance between the frame and that reference.
    pub distance: f32,
    /// Higher = more confident, ≤ 1 (module docs).
    pub confidence: f64,
    /// The frames the match used: min(seq, frames seen so far).
    pub frames: usize,
}

cpu::simd::multiversion! {
    /// `out[j] = q · rows[j]` for the rows `rows: [out.len(), q.len()]`, each dot product in
    /// f32 over sixteen lanes (the same bits on every vector path).
    fn dots_into / dots_into_on(q: &[f32], rows: &[f32], out: &mut [f32]) {
        const L: usize = 16;
        let dim = q.len();
        let body = dim / L * L;
        for (o, r) in out.iter_mut().zip(rows.chunks_exact(dim)) {
            let mut acc = [0.0f32; L];
            for i in (0..body).step_by(L) {
                let (a, b) = (&q[i..i + L], &r[i..i + L]);
                for l in 0..L {
                    acc[l] += a[l] * b[l];
                }
            }
            let mut dot = 0.0f32;
            for a in acc {
                dot += a;
            }
            for i in body..dim {
                dot += q[i] * r[i];
            }
            *o = dot;
        }
    }
}

/// Rows per parallel block of [`dots`].
const BLOCK_ROWS: usize = 512;

/// `q · r` for every row r of `rows`, on every core.
pub fn dots(q: &[f32], rows: &Descriptors) -> Result<Vec<f32>> {
    if q.len() != rows.dim {
        return Err(Error::Invalid(format!("a descriptor of {} values against rows of {}", q.len(), rows.dim)));
    }
    let mut out = vec![0.0f32; rows.len()];
    out.par_chunks_mut(BLOCK_ROWS)
        .zip(rows.data.par_chunks(BLOCK_ROWS * rows.dim))
        .for_each(|(o, r)| dots_into(q, r, o));
    Ok(out)
}

/// `1 − q · r` (at least 0) for every row r of `refs`: with unit rows and a unit `q`, the
/// cosine distances.
pub fn distances(q: &[f32], refs: &Descriptors) -> Result<Vec<f32>> {
    let mut d = dots(q, refs)?;
    d.iter_mut().for_each(|v| *v = (1.0 - *v).max(0.0));
    Ok(d)
}

/// Rows stored as bfloat16 (the upper half of each f32, rounded to nearest even): half the
/// bytes of f32 for a scan that reads every row each frame — a projected 28 000-reference map
/// in 256 directions is 14 MB instead of 29, which stays in a 32 MiB L3 cache with the rest of
/// a frame's work. Each value is within 2⁻⁸ of the f32 (relative), each cosine of unit rows
/// within about 10⁻⁴; the scan only ranks candidates (re-ranked on the full descriptors for
/// single frames) and feeds the sequence search.
#[derive(Clone, Debug, PartialEq)]
pub struct Bf16Rows {
    pub dim: usize,
    pub bits: Vec<u16>,
}

impl Bf16Rows {
    /// `rows` rounded to bfloat16 (a NaN stays a NaN).
    pub fn new(rows: &Descriptors) -> Bf16Rows {
        let bits = rows
            .data
            .par_iter()
            .map(|&v| {
                let b = v.to_bits();
                if v.is_nan() {
                    ((b >> 16) | 0x40) as u16
                } else {
                    ((b + 0x7fff + ((b >> 16) & 1)) >> 16) as u16
                }
            })
            .collect();
        Bf16Rows { dim: rows.dim, bits }
    }

    /// `1 − q · r` (at least 0) for every row r, on every core.
    pub fn distances(&self, q: &[f32]) -> Result<Vec<f32>> {
        if q.len() != self.dim {
            return Err(Error::Invalid(format!("a descriptor of {} values against rows of {}", q.len(), self.dim)));
        }
        let mut out = vec![0.0f32; self.bits.len() / self.dim.max(1)];
        out.par_chunks_mut(BLOCK_ROWS)
            .zip(self.bits.par_chunks(BLOCK_ROWS * self.dim))
            .for_each(|(o, r)| dots_bf16_into(q, r, o));
        out.iter_mut().for_each(|v| *v = (1.0 - *v).max(0.0));
        Ok(out)
    }
}

cpu::simd::multiversion! {
    /// [`dots_into`] with bfloat16 rows: `out[j] = q · rows[j]`, each value widened to f32.
    fn dots_bf16_into / dots_bf16_into_on(q: &[f32], rows: &[u16], out: &mut [f32]) {
        const L: usize = 16;
        let dim = q.len();
        let body = dim / L * L;
        for (o, r) in out.iter_mut().zip(rows.chunks_exact(dim)) {
            let mut acc = [0.0f32; L];
            for i in (0..body).step_by(L) {
                let (a, b) = (&q[i..i + L], &r[i..i + L]);
                for l in 0..L {
                    acc[l] += a[l] * f32::from_bits((b[l] as u32) << 16);
                }
            }
            let mut dot = 0.0f32;
            for a in acc {
                dot += a;
            }
            for i in body..dim {
                dot += q[i] * f32::from_bits((r[i] as u32) << 16);
            }
            *o = dot;
        }
    }
}

/// The nearest of `d` (the first on ties; NaN never) and the nearest outside ± `window` of
/// it (∞ if none).
fn best_and_second(d: &[f32], window: usize) -> (usize, f32, f32) {
    let mut best = 0;
    for (j, &v) in d.iter().enumerate() {
        if v < d[best] || d[best].is_nan() {
            best = j;
        }
    }
    let (lo, hi) = (best.saturating_sub(window), (best + window + 1).min(d.len()));
    let second = d[..lo].iter().chain(&d[hi..]).fold(f32::INFINITY, |m, &v| if v < m { v } else { m });
    (best, d[best], second)
}

/// A stream of query frames against one map (module docs).
pub struct Online<'m> {
    map: &'m Map,
    opts: Options,
    /// A projected map's references in bfloat16 ([`Bf16Rows`]), scanned for every frame.
    scan: Option<Bf16Rows>,
    /// The distance columns (enhanced when `opts.enhance`) of the last `seq` frames, oldest first.
    history: VecDeque<Vec<f32>>,
    velocities: Vec<usize>,
    seen: usize,
}

impl<'m> Online<'m> {
    /// A matcher of `map` with `opts`; refuses a sequence that no trajectory fits in the map,
    /// and a window that can leave the best match without a competitor (module docs), naming
    /// the largest window that works.
    pub fn new(map: &'m Map, opts: Options) -> Result<Self> {
        let velocities = Params::default().velocities;
        if opts.seq == 0 {
            return Err(Error::Invalid("--seq must be at least 1 (1: single frames)".into()));
        }
        // bounded first, so that no product below can wrap: a sequence past the map's length
        // has nothing to match
        if opts.seq > map.len() {
            return Err(Error::Invalid(format!(
                "--seq {}: the map holds {} references; give a --seq of at most the map's length",
                opts.seq,
                map.len()
            )));
        }
        let reach = (opts.seq - 1) * velocities.iter().max().copied().unwrap_or(100) / 100;
        if reach >= map.len() {
            return Err(Error::Invalid(format!(
                "--seq {}: a trajectory of {} frames spans up to {} references, and the map holds {}; give a shorter --seq",
                opts.seq,
                opts.seq,
                reach + 1,
                map.len()
            )));
        }
        let candidates = candidates(map.len(), opts.seq, &velocities);
        if let Err(most) = window_fits(candidates, opts.window) {
            let what = if opts.seq == 1 {
                format!("the map's {} references", map.len())
            } else {
                format!(
                    "the {candidates} starts of trajectories of {} frames in the map's {} references",
                    opts.seq,
                    map.len()
                )
            };
            let give = match most {
                Some(w) => format!("give --window {w} at most, or index more references"),
                None => "give a shorter --seq, or index more references".to_string(),
            };
            return Err(Error::Invalid(format!(
                "--window {}: the confidence compares the best match with the best outside ± {} of it, and {what} \
                 leave a match in their middle no competitor (they would need to be 2·window + 2 = {} or more), so \
                 its confidence could not be computed; {give}",
                opts.window,
                opts.window,
                opts.window.saturating_mul(2).saturating_add(2)
            )));
        }
        let scan = map.projection.as_ref().map(|p| Bf16Rows::new(&p.references));
        Ok(Online { map, opts, scan, history: VecDeque::new(), velocities, seen: 0 })
    }

    /// The frames pushed so far.
    pub fn seen(&self) -> usize {
        self.seen
    }

    /// Matches the next frame of the stream, `q`: its descriptor from [`Map::describe`].
    pub fn push(&mut self, q: &[f32]) -> Result<FrameMatch> {
        let map = self.map;
        let approx = match &map.projection {
            Some(p) => self.scan.as_ref().expect("made with the projection").distances(&dots(q, &p.basis)?)?,
            None => distances(q, &map.references)?,
        };
        self.seen += 1;
        let exact = |j: usize| -> f32 {
            let r = map.references.row(j);
            let mut out = [0.0f32];
            dots_into(q, r, &mut out);
            (1.0 - out[0]).max(0.0)
        };
        if self.opts.seq == 1 {
            let w = self.opts.window;
            let (reference, distance, confidence) = match (&map.projection, self.opts.rerank) {
                (None, _) => {
                    let (b, d, s) = best_and_second(&approx, w);
                    (b, d, confidence_of(d as f64, s as f64, w)?)
                }
                (Some(_), 0) => {
                    let (b, d, s) = best_and_second(&approx, w);
                    (b, exact(b), confidence_of(d as f64, s as f64, w)?)
                }
                (Some(_), _) => {
                    let (b, d, s) = self.rerank(&approx, &exact);
                    (b, d, confidence_of(d as f64, s as f64, w)?)
                }
            };
            return Ok(FrameMatch { reference, distance, confidence, frames: 1 });
        }
        let col = if self.opts.enhance { seqslam::enhance_column(&approx, ENHANCE_WINDOW) } else { approx };
        self.history.push_back(col);
        if self.history.len() > self.opts.seq {
            self.history.pop_front();
        }
        let len = self.history.len();
        let cols: Vec<&[f32]> = self.history.iter().map(Vec::as_slice).collect();
        let p = Params {
            ds: len - 1,
            velocities: self.velocities.clone(),
            match_window: 2 * self.opts.window,
            k: 1,
            ..Params::default()
        };
        let (top, second) = seqslam::search(&cols, &p);
        let &(cost, start, v) = top.first().ok_or_else(|| {
            Error::Invalid(format!("no trajectory of {len} frames fits in a map of {} references", map.len()))
        })?;
        let shift = if self.opts.enhance { enhance_floor() * len as f64 } else { 0.0 };
        let reference = (start + (len - 1) * v / 100).min(map.len() - 1);
        Ok(FrameMatch {
            reference,
            distance: exact(reference),
            confidence: confidence_of(cost + shift, second + shift, self.opts.window)?,
            frames: len,
        })
    }

    /// The best and second-best of the `rerank` nearest references by projected distance,
    /// re-ranked by their full descriptors' distances (`exact`); the second is the nearest of
    /// them outside ± window of the best, else the projected one.
    fn rerank(&self, approx: &[f32], exact: &dyn Fn(usize) -> f32) -> (usize, f32, f32) {
        let mut top = TopK::new(self.opts.rerank.min(approx.len()));
        for (j, &d) in approx.iter().enumerate() {
            top.offer(j, d);
        }
        let idx: Vec<usize> = top.best.iter().map(|b| b.index).collect();
        let mut scored: Vec<(f32, usize)> = idx.iter().map(|&j| (exact(j), j)).collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let (dist, best) = scored[0];
        let w = self.opts.window;
        let outside = |j: usize| j + w < best || j > best + w;
        let second = match scored.iter().find(|(_, j)| outside(*j)) {
            Some(&(d, _)) => d,
            None => best_and_second_at(approx, best, w),
        };
        (best, dist, second)
    }
}

/// The candidates the confidence of a match of `seq` frames chooses among in a map of `n`
/// references: the references for single frames, else the starts of the slowest
/// trajectories (those that fit the most starts).
fn candidates(n: usize, seq: usize, velocities: &[usize]) -> usize {
    let slowest = velocities.iter().min().copied().unwrap_or(100);
    n.saturating_sub((seq - 1) * slowest / 100)
}

/// Whether ± `window` around any of `candidates` leaves one outside it (there are
/// 2·window + 2 at least); if not, the largest window that would (`None`: none would).
fn window_fits(candidates: usize, window: usize) -> std::result::Result<(), Option<usize>> {
    let most = candidates.checked_sub(2).map(|c| c / 2);
    match most {
        Some(m) if window <= m => Ok(()),
        _ => Err(most),
    }
}

/// [`seqslam::confidence`] of `best` and `second`, refusing a second best that is missing (∞):
/// `seqslam::confidence` reads that as 1, and [`Online::new`]'s window check rules it out, so
/// this is the last guard against reporting a confidence that was never computed.
fn confidence_of(best: f64, second: f64, window: usize) -> Result<f64> {
    if second.is_infinite() {
        return Err(Error::Invalid(format!(
            "no candidate outside ± {window} of the best match: its confidence cannot be computed; give a smaller --window"
        )));
    }
    Ok(confidence(best, second))
}

/// The nearest of `d` outside ± `window` of `best` (∞ if none).
fn best_and_second_at(d: &[f32], best: usize, window: usize) -> f32 {
    let (lo, hi) = (best.saturating_sub(window), (best + window + 1).min(d.len()));
    d[..lo].iter().chain(&d[hi..]).fold(f32::INFINITY, |m, &v| if v < m { v } else { m })
}

/// The least value [`seqslam::enhance_column`] can give with [`ENHANCE_WINDOW`]: a z-score
/// with the n − 1 divisor over m cells is ≥ −(m − 1)/√m, and m ≤ 2·⌊R/2⌋ + 1.
pub fn enhance_floor() -> f64 {
    let m = (2 * (ENHANCE_WINDOW / 2) + 1) as f64;
    (m - 1.0) / m.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// Every compiled copy of the distance kernel gives the scalar copy's bits.
    #[test]
    fn every_isa_copy_of_the_distances_gives_the_same_bits() {
        for dim in LENGTHS {
            let q = values(dim, 1);
            let rows = values(dim * 9, 2);
            let run = |isa: Isa| {
                let mut out = vec![f32::NAN; 9];
                dots_into_on(isa, &q, &rows, &mut out);
                bits(&out)
            };
            let want = run(Isa::Scalar);
            for isa in Isa::available() {
                assert_eq!(run(isa), want, "{}: dim {dim}", isa.describe());
            }
        }
    }

    /// Every compiled copy of the bfloat16 kernel gives the scalar copy's bits, and the
    /// bfloat16 values are the f32 ones rounded to nearest (even) in their upper 16 bits.
    #[test]
    fn bfloat16_rows_round_to_nearest_and_every_copy_agrees() {
        for dim in LENGTHS {
            let q = values(dim, 3);
            let rows = Descriptors::new(dim, values(dim * 9, 4)).unwrap();
            let b = Bf16Rows::new(&rows);
            assert_eq!(rows.data.len(), b.bits.len());
            for (&v, &h) in rows.data.iter().zip(&b.bits) {
                let back = f32::from_bits((h as u32) << 16);
                assert!((back - v).abs() <= v.abs() * 2f32.powi(-8), "{v} → {back}");
            }
            let run = |isa: Isa| {
                let mut out = vec![f32::NAN; 9];
                dots_bf16_into_on(isa, &q, &b.bits, &mut out);
                bits(&out)
            };
            let want = run(Isa::Scalar);
            for isa in Isa::available() {
                assert_eq!(run(isa), want, "{}: dim {dim}", isa.describe());
            }
        }
        // ties round to even: 1 + 2⁻⁸ (halfway) stays 1, 1 + 3·2⁻⁸ goes up
        let r = Descriptors::new(2, vec![1.0 + 2f32.powi(-8), 1.0 + 3.0 * 2f32.powi(-8)]).unwrap();
        let b = Bf16Rows::new(&r);
        assert_eq!(b.bits, vec![0x3f80, 0x3f82]);
    }

    /// The enhancement's floor holds for the most extreme column there is (one low cell among
    /// equal ones), and the best and second-best skip the window.
    #[test]
    fn the_floor_bounds_the_enhancement_and_the_window_is_skipped() {
        let mut col = vec![1.0f32; 40];
        col[20] = 0.0;
        let e = seqslam::enhance_column(&col, ENHANCE_WINDOW);
        // f32::min skips NaN, so finiteness is asked first
        assert!(e.iter().all(|v| v.is_finite()), "{e:?}");
        let min = e.iter().fold(f32::INFINITY, |m, &v| m.min(v)) as f64;
        assert!(min >= -enhance_floor() - 1e-6 && min < -enhance_floor() + 1e-3, "{min} vs {}", -enhance_floor());
        let d = [0.5, 0.4, 0.1, 0.2, 0.3, 0.45, 0.35];
        assert_eq!(best_and_second(&d, 1), (2, 0.1, 0.3));
        assert_eq!(best_and_second(&d, 10).2, f32::INFINITY);
        assert_eq!(confidence(0.1, f64::INFINITY), 1.0);
        assert!((confidence(0.1, 0.4) - 0.75).abs() < 1e-12);
    }
}
