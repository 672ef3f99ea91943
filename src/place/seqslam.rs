//! SeqSLAM as in OpenSeqSLAM (Milford & Wyeth 2012; DESIGN.md §6).
//!
//! 1. Patch normalisation: each 8×8 patch of a grey frame to zero mean and unit
//!    standard deviation (a constant patch becomes 0; edge patches of frames whose
//!    size is not a multiple of 8 are normalised as the smaller patches they are).
//! 2. Difference matrix D[q, r] = mean absolute difference of the normalised frames.
//! 3. Local contrast enhancement along the reference axis: each D[q, r] becomes
//!    (D[q, r] − μ) / σ over references r − R/2 ..= r + R/2 (clipped at the ends;
//!    σ with the n − 1 divisor, as MATLAB's `std`; R = 10), then the whole matrix is
//!    shifted so its minimum is 0.
//! 4. Trajectory search: for query q, the ds + 1 queries q − ds/2 ..= q − ds/2 + ds
//!    (OpenSeqSLAM's window, centred on q) against references s + ⌊k·v⌋, k = 0..=ds,
//!    for velocities v = 0.8, 0.9, …, 1.2; a trajectory past the last reference costs ∞.
//!    Each start s keeps its cheapest velocity. Queries without a full window (the
//!    first and last ds/2) get no match, as in OpenSeqSLAM.
//! 5. The match is the cheapest start s (the reference reported is the one the
//!    trajectory passes at q, s + ⌊ds/2·v⌋); its score is best cost / best cost of the
//!    starts outside s ± R/2 (lower is better); confidence = 1 − score.
//!
//! Steps 3–5 are [`sequence_search`], which takes any difference or distance matrix
//! block by block: the `seqslam-*` methods of descriptors run it on their cosine
//! distances (SeqCNNSLAM's idea), with or without the enhancement.
//!
//! It scales by streaming over blocks of queries: only a block's columns of D (plus
//! the ds-frame halo) are ever in memory, D is computed tile by tile (on the CPU by
//! [`crate::cpu::difference`]: AVX-512 or AVX2 register blocks over reference tiles that
//! stay in cache; on the GPU when that backend is chosen), and the global shift of step 3 is applied at the end (a
//! constant added to every cell adds (ds + 1)× it to every trajectory and so does not
//! change which one is cheapest).
//!
//! [`enhance_column`] and [`search`] work on any block of a difference (or distance)
//! matrix, so other sequence matchers can reuse them.

use super::distance::Grid;
use super::metrics::QueryMatch;
use super::Descriptors;
use crate::cpu;
use crate::error::{Error, Result};
use crate::gpu;
use crate::Backend;
use rayon::prelude::*;

/// OpenSeqSLAM's parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    /// Patch side of the normalisation (8).
    pub patch: usize,
    /// Contrast-enhancement window along the reference axis (10).
    pub enhance_window: usize,
    /// Trajectory length: ds + 1 queries (10).
    pub ds: usize,
    /// Velocities in hundredths of a reference frame per query frame (80, 90, …, 120).
    pub velocities: Vec<usize>,
    /// Starts within ± this/2 of the best are excluded from the second best (10).
    pub match_window: usize,
    /// Candidates kept per query (for R@5).
    pub k: usize,
    /// Round the patch-normalised values to multiples of 1/16 (bytes) before the difference
    /// matrix ([`crate::cpu::difference_u8`]): each value off by at most 1/32, the whole SeqSLAM
    /// ~3× faster on the CPU (README: measured on Zen 1). Off by default (OpenSeqSLAM's f32).
    pub quantise: bool,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            patch: 8,
            enhance_window: 10,
            ds: 10,
            velocities: vec![80, 90, 100, 110, 120],
            match_window: 10,
            k: 5,
            quantise: false,
        }
    }
}

/// Queries per streamed block.
const BLOCK_Q: usize = 512;
/// References per GPU tile.
const TILE_R: usize = 4096;

/// Patch normalisation of grey frames `frames: [N, H·W]` (row-major `h × w`).
pub fn patch_normalise(frames: &[f32], h: usize, w: usize, patch: usize) -> Vec<f32> {
    let mut out = frames.to_vec();
    out.par_chunks_mut(h * w).for_each(|img| {
        for y0 in (0..h).step_by(patch) {
            for x0 in (0..w).step_by(patch) {
                let (y1, x1) = ((y0 + patch).min(h), (x0 + patch).min(w));
                let cells = || (y0..y1).flat_map(move |y| (x0..x1).map(move |x| y * w + x));
                let m = ((y1 - y0) * (x1 - x0)) as f64;
                let mean = cells().map(|i| img[i] as f64).sum::<f64>() / m;
                let var = cells().map(|i| (img[i] as f64 - mean).powi(2)).sum::<f64>() / m;
                let sd = var.sqrt();
                for i in cells() {
                    img[i] = if sd > 0.0 { ((img[i] as f64 - mean) / sd) as f32 } else { 0.0 };
                }
            }
        }
    });
    out
}

/// The difference matrix for queries `q0..q1`: `[q1 − q0, Nr]`, query-major.
pub fn difference_rows(q: &Descriptors, r: &Descriptors, q0: usize, q1: usize, backend: Backend) -> Result<Vec<f32>> {
    let nr = r.len();
    match backend {
        Backend::Cpu => Ok(cpu::difference::matrix(q.rows(q0..q1), r.rows(0..nr), q.dim)),
        Backend::Gpu => {
            let mut out = vec![0.0f32; (q1 - q0) * nr];
            let ctx = gpu::context()?;
            let qb = ctx.upload(q.rows(q0..q1));
            for r0 in (0..nr).step_by(TILE_R) {
                let r1 = (r0 + TILE_R).min(nr);
                let rb = ctx.upload(r.rows(r0..r1));
                let d = ctx.download(&gpu::difference::mean_abs_diff(ctx, &qb, &rb, q1 - q0, r1 - r0, q.dim))?;
                for i in 0..q1 - q0 {
                    out[i * nr + r0..i * nr + r1].copy_from_slice(&d[i * (r1 - r0)..(i + 1) * (r1 - r0)]);
                }
            }
            Ok(out)
        }
    }
}

/// Contrast enhancement of one query's column `d: [Nr]` along the reference axis
/// (before the global shift). A window with σ = 0 gives 0.
///
/// Each cell's window sums Σd and Σd² are taken in f64 over its window in order (no
/// running prefix sums along the column: the cells are independent, so the unclipped
/// interior runs as vector code, `enhance_interior`; the work is O(window) a cell, fine for
/// OpenSeqSLAM's R = 10); μ and σ² in f64, then `(d − μ) / σ` in f32, which the result is
/// rounded to anyway (f32 division and square root run at twice the lanes and several times
/// the rate of f64's). Where σ² is positive but outside f32's normal range (σ below ~1e-19 or
/// above ~1e19), the cell is taken in f64.
pub fn enhance_column(d: &[f32], window: usize) -> Vec<f32> {
    let n = d.len();
    let half = window / 2;
    // cell i's window, sums and size
    let sums = |i: usize| {
        let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
        let (s1, s2) = window_sums(&d[a..b]);
        (s1, s2, (b - a) as f64)
    };
    let mut exact = false;
    let mut edge = |i: usize| {
        let (s1, s2, m) = sums(i);
        let (z, flag) = z_score(d[i], s1, s2, m);
        exact |= flag;
        z
    };
    // the cells whose windows are not clipped all have 2·half + 1 cells
    let (lo, hi) = (half.min(n), n.saturating_sub(half).max(half.min(n)));
    let mut out: Vec<f32> = Vec::with_capacity(n);
    out.extend((0..lo).map(&mut edge));
    out.resize(hi, 0.0);
    let interior = enhance_interior(d, half, &mut out[lo..hi]);
    out.extend((hi..n).map(&mut edge));
    if exact || interior {
        for (i, o) in out.iter_mut().enumerate() {
            let (s1, s2, m) = sums(i);
            if z_score(d[i], s1, s2, m).1 {
                *o = z_exact(d[i], s1, s2, m);
            }
        }
    }
    out
}

/// Σx and Σx² of `x` in f64, in order.
#[inline(always)]
fn window_sums(x: &[f32]) -> (f64, f64) {
    x.iter().fold((0.0f64, 0.0f64), |(s1, s2), &v| (s1 + v as f64, s2 + v as f64 * v as f64))
}

/// The enhanced value of `x` in a window of `m` cells with sums `s1`, `s2` (f64), and whether
/// it needs [`z_exact`] instead: σ² > 0 outside f32's normal range (its f32 square root would
/// be 0, ∞ or short of bits).
#[inline(always)]
fn z_score(x: f32, s1: f64, s2: f64, m: f64) -> (f32, bool) {
    let (mean, var) = moments(s1, s2, m);
    let sd = (var as f32).sqrt();
    let z = ((x as f64 - mean) as f32) / sd;
    // `&` and `|`, not `&&`: no branches, so the caller's lanes stay one vector
    let fits = (var >= f32::MIN_POSITIVE as f64) & (var <= f32::MAX as f64);
    (if sd > 0.0 { z } else { 0.0 }, (var > 0.0) & !fits)
}

/// [`z_score`]'s value in f64, for the cells it flags.
fn z_exact(x: f32, s1: f64, s2: f64, m: f64) -> f32 {
    let (mean, var) = moments(s1, s2, m);
    ((x as f64 - mean) / var.sqrt()) as f32
}

/// μ and σ² (the n − 1 divisor; 0 for one cell) of a window of `m` cells from its sums.
#[inline(always)]
fn moments(s1: f64, s2: f64, m: f64) -> (f64, f64) {
    let mean = s1 * (1.0 / m);
    let var = if m > 1.0 { (s2 - m * mean * mean).max(0.0) * (1.0 / (m - 1.0)) } else { 0.0 };
    (mean, var)
}

cpu::simd::multiversion! {
    /// The cells `half .. half + out.len()` of [`enhance_column`], whose windows are not
    /// clipped (all `2·half + 1` wide), eight at a time (each cell's sums in its own lane, in
    /// the window's order: the scalar bits); true if some cell needs its f64 value.
    fn enhance_interior / enhance_interior_on(d: &[f32], half: usize, out: &mut [f32]) -> bool {
        // the sums eight cells at a time in registers, then the chunk's z-scores in one loop
        // (which the compiler vectorises; written per lane, the selects became branches)
        const L: usize = 8;
        const CHUNK: usize = 64;
        let w = 2 * half + 1;
        let m = w as f64;
        let mut bad = 0u32;
        let (mut s1, mut s2) = ([0.0f64; CHUNK], [0.0f64; CHUNK]);
        for c0 in (0..out.len()).step_by(CHUNK) {
            let len = CHUNK.min(out.len() - c0);
            let whole = len / L * L;
            for c in (0..whole).step_by(L) {
                // cell half + c0 + c + l's window starts at c0 + c + l
                let (mut a1, mut a2) = ([0.0f64; L], [0.0f64; L]);
                for t in 0..w {
                    let x = &d[c0 + c + t..][..L];
                    for l in 0..L {
                        let v = x[l] as f64;
                        a1[l] += v;
                        a2[l] += v * v;
                    }
                }
                s1[c..c + L].copy_from_slice(&a1);
                s2[c..c + L].copy_from_slice(&a2);
            }
            for j in whole..len {
                (s1[j], s2[j]) = window_sums(&d[c0 + j..][..w]);
            }
            let (o, x) = (&mut out[c0..c0 + len], &d[half + c0..][..len]);
            for j in 0..len {
                let (z, flag) = z_score(x[j], s1[j], s2[j], m);
                o[j] = z;
                bad |= flag as u32;
            }
        }
        bad != 0
    }
}

/// Starts per block of [`search`]: the block's stretch of each of the ds + 1 columns, widened
/// to f64 once for all the velocities (11 × ~2 KiB), stays in L1 while they are summed.
const STARTS_PER_BLOCK: usize = 256;

/// Starts per register group of [`trajectory_sums`] on AVX-512: their sums stay in eight
/// registers of f64 while a chain's columns are added — eight independent chains of additions,
/// where two (16 starts) waited on each add's latency. Measured on the Xeon (AVX-512F), one
/// thread, 28 000 references: 302–324 µs a query against 350–399 for 16 and 335–431 for 32.
const GROUP_AVX512: usize = 64;
/// The same on the other paths: on AVX2, 64 sums fill all 16 registers and spill; measured on
/// Zen 1 (EPYC, AVX2), one thread, 28 000 references, with the trie: 544–563 µs a query for 32
/// against 568–616 for 64 (on the Xeon's AVX2 path 16, 32 and 64 measured alike).
const GROUP_OTHER: usize = 32;

/// A chain of the trajectory trie: the cells (offsets into the widened stretches) that a set
/// of velocities visits after its parent chain's cells, in column order, and the velocities
/// (indices into the velocity list) whose trajectories end here. OpenSeqSLAM's five
/// velocities share most of their cells (0.8 and 0.9 their first six, 1.0 and 1.1 their first
/// ten), so a start's five sums take 33 additions instead of 55, each the same addition in the
/// same order as in the velocity's own sum from zero: the same bits.
#[derive(Clone, Debug, PartialEq)]
struct Chain {
    parent: Option<usize>,
    cells: Vec<usize>,
    ends: Vec<usize>,
}

/// The trie of `paths` (each velocity's cells, all of one length), parents before children.
fn trie(paths: &[Vec<usize>]) -> Vec<Chain> {
    fn grow(paths: &[Vec<usize>], set: Vec<usize>, k: usize, parent: Option<usize>, out: &mut Vec<Chain>) {
        let (first, len) = (&paths[set[0]], paths[set[0]].len());
        let mut end = k;
        while end < len && set.iter().all(|&i| paths[i][end] == first[end]) {
            end += 1;
        }
        let at = out.len();
        let ends = if end == len { set.clone() } else { Vec::new() };
        out.push(Chain { parent, cells: first[k..end].to_vec(), ends });
        if end < len {
            // the paths that go on to the same cell, in the order they first appear
            let mut groups: Vec<(usize, Vec<usize>)> = Vec::new();
            for &i in &set {
                match groups.iter_mut().find(|g| g.0 == paths[i][end]) {
                    Some(g) => g.1.push(i),
                    None => groups.push((paths[i][end], vec![i])),
                }
            }
            for (_, g) in groups {
                grow(paths, g, end, Some(at), out);
            }
        }
    }
    let mut out = Vec::new();
    if !paths.is_empty() {
        grow(paths, (0..paths.len()).collect(), 0, None, &mut out);
    }
    out
}

cpu::simd::multiversion! {
    /// Every velocity's trajectory sums for `len` starts: `sums[v·len + s] = Σ_o cells[o + s]`
    /// over velocity v's cells o, in f64 and column order, walking the trie `chains` (each
    /// chain goes on from its parent's sums, kept in `saved: [chains, group]`). The starts go
    /// in groups of `group` ([`GROUP_AVX512`] or [`GROUP_OTHER`]) whose sums stay in registers
    /// along a chain (one load and one add per cell).
    fn trajectory_sums / trajectory_sums_on(
        cells: &[f64],
        chains: &[Chain],
        len: usize,
        group: usize,
        saved: &mut [f64],
        sums: &mut [f64],
    ) {
        if group == GROUP_AVX512 {
            sums_in_groups::<GROUP_AVX512>(cells, chains, len, saved, sums)
        } else {
            sums_in_groups::<GROUP_OTHER>(cells, chains, len, saved, sums)
        }
    }
}

/// [`trajectory_sums`] in groups of `G` starts (compiled into each of its copies).
#[inline(always)]
fn sums_in_groups<const G: usize>(cells: &[f64], chains: &[Chain], len: usize, saved: &mut [f64], sums: &mut [f64]) {
    let whole = len / G * G;
    for g in (0..whole).step_by(G) {
        for (n, ch) in chains.iter().enumerate() {
            let mut a = [0.0f64; G];
            if let Some(p) = ch.parent {
                a.copy_from_slice(&saved[p * G..][..G]);
            }
            for &off in &ch.cells {
                let c = &cells[off + g..][..G];
                for l in 0..G {
                    a[l] += c[l];
                }
            }
            saved[n * G..][..G].copy_from_slice(&a);
            for &v in &ch.ends {
                sums[v * len + g..][..G].copy_from_slice(&a);
            }
        }
    }
    for s in whole..len {
        for (n, ch) in chains.iter().enumerate() {
            let a0 = ch.parent.map_or(0.0, |p| saved[p * G]);
            let a = ch.cells.iter().fold(a0, |a, &off| a + cells[off + s]);
            saved[n * G] = a;
            for &v in &ch.ends {
                sums[v * len + s] = a;
            }
        }
    }
}

cpu::simd::multiversion! {
    /// Each start's cheapest velocity: `cost[s], vel[s]` = the first smallest of
    /// `sums[i·len + s]` over the velocities `vels[i]` in order (∞ and 0 if none is below ∞;
    /// a NaN sum is never the cheapest). The costs are written whole and never read: an in-place
    /// update (`cost = if a < cost { a } else { cost }`) became a masked store (`vmaskmovpd`,
    /// microcoded on Zen 1; about a quarter of the search's time there).
    fn cheapest / cheapest_on(sums: &[f64], vels: &[usize], len: usize, cost: &mut [f64], vel: &mut [usize]) {
        const L: usize = 8;
        let whole = len / L * L;
        for s0 in (0..whole).step_by(L) {
            let (mut c, mut w) = ([f64::INFINITY; L], [0usize; L]);
            for (i, &v) in vels.iter().enumerate() {
                let a = &sums[i * len + s0..][..L];
                for l in 0..L {
                    let better = a[l] < c[l];
                    c[l] = if better { a[l] } else { c[l] };
                    w[l] = if better { v } else { w[l] };
                }
            }
            cost[s0..s0 + L].copy_from_slice(&c);
            vel[s0..s0 + L].copy_from_slice(&w);
        }
        for s in whole..len {
            let (mut c, mut w) = (f64::INFINITY, 0usize);
            for (i, &v) in vels.iter().enumerate() {
                let a = sums[i * len + s];
                if a < c {
                    (c, w) = (a, v);
                }
            }
            (cost[s], vel[s]) = (c, w);
        }
    }
}

cpu::simd::multiversion! {
    /// `dst[..src.len()]` becomes `src` widened to f64 (on the widest vector path).
    fn widen / widen_on(src: &[f32], dst: &mut [f64]) {
        for (d, &x) in dst.iter_mut().zip(src) {
            *d = x as f64;
        }
    }
}

cpu::simd::multiversion! {
    /// The smallest of `x` (∞ if empty), in lanes so it vectorises (`min` is exact, so
    /// the order does not matter).
    fn min_of / min_of_on(x: &[f64]) -> f64 {
        let mut m = [f64::INFINITY; 8];
        let chunks = x.chunks_exact(8);
        let rest = chunks.remainder().iter().fold(f64::INFINITY, |m, &c| if c < m { c } else { m });
        for c in chunks {
            for l in 0..8 {
                m[l] = if c[l] < m[l] { c[l] } else { m[l] };
            }
        }
        m.iter().fold(rest, |a, &b| if b < a { b } else { a })
    }
}

/// One query's trajectory search over enhanced columns `cols` (ds + 1 of them, `[Nr]` each,
/// unshifted; any block of a difference matrix enhanced along the reference axis): the `k`
/// cheapest starts as (cost, start, velocity), cheapest first, and the cheapest cost outside
/// ± match_window/2 of the best (∞ if none).
///
/// A trajectory's cost is its ds + 1 cells added in f64 in column order; each start tries the
/// velocities in order and keeps the first cheapest. The starts run in blocks of
/// `STARTS_PER_BLOCK`: each column's stretch that any velocity reaches from the block is
/// widened to f64 once, then the velocities' sums walk the trie of their cells
/// (`trajectory_sums`, on the widest vector path) and each start keeps its cheapest
/// (`cheapest`).
pub fn search(cols: &[&[f32]], p: &Params) -> Found {
    SCRATCH.with(|s| search_in(cols, p, &mut s.borrow_mut()))
}

/// [`search`]'s buffers, kept per thread: a query's costs and velocities are 16 bytes a
/// reference (448 KiB at 28 000), which the allocator would map and fault in afresh for
/// every query.
#[derive(Default)]
struct Scratch {
    cost: Vec<f64>,
    vel: Vec<usize>,
    wide: Vec<f64>,
    acc: Vec<f64>,
    saved: Vec<f64>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

fn search_in(cols: &[&[f32]], p: &Params, s: &mut Scratch) -> Found {
    let nr = cols[0].len();
    // each start's cheapest cost and its velocity (two arrays, so the update vectorises),
    // written block by block; a start's velocity is read only where its cost is finite
    let (cost, vel) = (&mut s.cost, &mut s.vel);
    cost.resize(nr, f64::INFINITY);
    vel.resize(nr, 0);
    let (vmin, vmax) =
        (p.velocities.iter().min().copied().unwrap_or(0), p.velocities.iter().max().copied().unwrap_or(0));
    // column k's stretch for starts s0..s1 begins at its slowest offset, k·vmin/100, past s0
    let lo: Vec<usize> = (0..cols.len()).map(|k| k * vmin / 100).collect();
    // the widened stretches, one buffer: column k's at k·stride (a stretch is at most the
    // block's starts plus k·(vmax − vmin)/100 cells)
    let stride = STARTS_PER_BLOCK + p.ds * vmax / 100;
    let wide = &mut s.wide;
    wide.resize(cols.len() * stride, 0.0);
    // the velocities whose trajectories fit: (v, starts, where each column's cells begin in `wide`)
    let live: Vec<(usize, usize, Vec<usize>)> = p
        .velocities
        .iter()
        .filter(|&&v| p.ds * v / 100 < nr)
        .map(|&v| (v, nr - p.ds * v / 100, lo.iter().enumerate().map(|(k, l)| k * stride + k * v / 100 - l).collect()))
        .collect();
    let starts = live.iter().map(|l| l.1).max().unwrap_or(0);
    cost[starts..].fill(f64::INFINITY);
    // every velocity's sums of a block, one row each, from the trie of their cells
    let (nv, vels) = (live.len(), live.iter().map(|l| l.0).collect::<Vec<usize>>());
    let chains = trie(&live.iter().map(|l| l.2.clone()).collect::<Vec<_>>());
    let group = if cpu::gemm::active_isa() == cpu::gemm::Isa::Avx512 { GROUP_AVX512 } else { GROUP_OTHER };
    let (acc, saved) = (&mut s.acc, &mut s.saved);
    acc.resize(STARTS_PER_BLOCK * nv, 0.0);
    saved.resize(chains.len() * group, 0.0);
    for s0 in (0..starts).step_by(STARTS_PER_BLOCK) {
        let s1 = (s0 + STARTS_PER_BLOCK).min(starts);
        let len = s1 - s0;
        for (k, (w, col)) in wide.chunks_exact_mut(stride).zip(cols).enumerate() {
            widen(&col[lo[k] + s0..(k * vmax / 100 + s1).min(nr)], w);
        }
        // (a velocity's sums past its last start read stale cells of `wide`, then become ∞)
        trajectory_sums(wide, &chains, len, group, saved, &mut acc[..nv * len]);
        for (i, (_, valid, _)) in live.iter().enumerate() {
            let e = s1.min(*valid).max(s0) - s0;
            acc[i * len + e..(i + 1) * len].fill(f64::INFINITY);
        }
        cheapest(&acc[..nv * len], &vels, len, &mut cost[s0..s1], &mut vel[s0..s1]);
    }
    let (cost, vel) = (&cost[..nr], &vel[..nr]);
    // the k cheapest starts by (cost, start), in one pass (starts arrive in order, so a tie
    // goes after the equal costs already kept)
    let k = p.k.max(1);
    let mut top: Vec<(f64, usize, usize)> = Vec::with_capacity(k + 1);
    for (c0, chunk) in cost.chunks(TOP_CHUNK).enumerate() {
        // once k are kept, a chunk none of whose costs is ≤ the worst kept changes nothing
        // (`min_of` skips no finite cost, and a cost equal to the worst goes through the exact
        // test below, so ties and ±0 are decided there)
        if top.len() == k && min_of(chunk) > top[k - 1].0 {
            continue;
        }
        for (j, &c) in chunk.iter().enumerate() {
            // `c > worst kept` first: one compare for the common case, the same answer as total_cmp
            if !c.is_finite() || (top.len() == k && (c > top[k - 1].0 || c.total_cmp(&top[k - 1].0).is_ge())) {
                continue;
            }
            let s = c0 * TOP_CHUNK + j;
            let at = top.partition_point(|t| t.0.total_cmp(&c).is_le());
            top.insert(at, (c, s, vel[s]));
            top.truncate(k);
        }
    }
    if top.is_empty() {
        return (Vec::new(), f64::INFINITY);
    }
    let s0 = top[0].1;
    let half = p.match_window / 2;
    // starts s with s + half < s0 or s > s0 + half
    let second = min_of(&cost[..s0.saturating_sub(half)]).min(min_of(&cost[(s0 + half + 1).min(nr)..]));
    (top, second)
}

/// Costs per chunk of the top-k pass, which skips a chunk whose smallest cost cannot be kept.
const TOP_CHUNK: usize = 64;

/// A query's search result: the cheapest starts (cost, start, velocity) and the second-best cost.
pub type Found = (Vec<(f64, usize, usize)>, f64);

/// What [`seqslam`] returns.
#[derive(Clone, Debug)]
pub struct Output {
    /// One per query; `None` for queries without a full trajectory window.
    pub matches: Vec<Option<QueryMatch>>,
    /// The global minimum of the enhanced matrix (subtracted by the shift).
    pub min_enhanced: f64,
}

/// SeqSLAM of grey frames `q: [Nq, H·W]` against `r: [Nr, H·W]` (frames of `h × w`),
/// already patch-normalised or not (`normalise`). With `grid`, also fills that
/// subsample of the shifted, enhanced difference matrix.
pub fn seqslam(
    q: &Descriptors,
    r: &Descriptors,
    (h, w): (usize, usize),
    p: &Params,
    backend: Backend,
    grid: Option<&mut Grid>,
) -> Result<Output> {
    if q.dim != r.dim || q.dim != h * w {
        return Err(Error::Invalid(format!(
            "seqslam: frames of {} (queries) and {} (references) values, expected {h}×{w}",
            q.dim, r.dim
        )));
    }
    if p.ds == 0 || p.velocities.is_empty() || p.patch == 0 {
        return Err(Error::Invalid("seqslam: ds, patch size and velocities must be positive".into()));
    }
    let (dim, nq, nr) = (q.dim, q.len(), r.len());
    let normalise = |d: &Descriptors| patch_normalise(&d.data, h, w, p.patch);
    let (qn, rn) = if p.quantise {
        if dim > cpu::difference_u8::MAX_DIM {
            return Err(Error::Invalid(format!(
                "seqslam --quantise: frames of {dim} values, at most {} (leave --quantise off)",
                cpu::difference_u8::MAX_DIM
            )));
        }
        let (qu, ru) = (cpu::difference_u8::quantise(&normalise(q)), cpu::difference_u8::quantise(&normalise(r)));
        if backend == Backend::Cpu {
            let rows = |c0: usize, c1: usize| Ok(cpu::difference_u8::matrix(&qu[c0 * dim..c1 * dim], &ru, dim));
            return sequence_search(nq, nr, p, true, rows, grid);
        }
        // the GPU's f32 kernel on the dequantised values (within f32 rounding of the CPU's bytes)
        (cpu::difference_u8::dequantise(&qu), cpu::difference_u8::dequantise(&ru))
    } else {
        (normalise(q), normalise(r))
    };
    let (qn, rn) = (Descriptors { dim, data: qn }, Descriptors { dim, data: rn });
    sequence_search(nq, nr, p, true, |c0, c1| difference_rows(&qn, &rn, c0, c1, backend), grid)
}

/// SeqSLAM's steps 3–5 on any `nq × nr` difference or distance matrix (lower = more alike):
/// `rows(q0, q1)` gives the rows of queries `q0..q1`, `[q1 − q0, nr]` query-major, and is
/// called once per block of queries (with its halo), so the matrix is never whole in memory.
/// With `enhance`, each row is contrast-enhanced ([`enhance_column`]) and the matrix shifted to
/// a minimum of 0, as in OpenSeqSLAM; without, the trajectories sum the matrix as it is.
/// `seqslam` runs it on mean absolute differences of patch-normalised frames; the
/// `seqslam-*` methods of descriptors on their cosine distances (as SeqCNNSLAM does).
pub fn sequence_search(
    nq: usize,
    nr: usize,
    p: &Params,
    enhance: bool,
    mut rows: impl FnMut(usize, usize) -> Result<Vec<f32>>,
    grid: Option<&mut Grid>,
) -> Result<Output> {
    if p.ds == 0 || p.velocities.is_empty() {
        return Err(Error::Invalid("sequence search: ds and velocities must be positive".into()));
    }
    let c = p.ds / 2;
    let mut raw: Vec<Option<Found>> = vec![None; nq];
    let mut gmin = f64::INFINITY;
    let mut grid_raw: Vec<(usize, usize, f32)> = Vec::new();
    for b0 in (0..nq).step_by(BLOCK_Q) {
        let b1 = (b0 + BLOCK_Q).min(nq);
        // columns needed: every query whose window overlaps a query of this block
        let (c0, c1) = (b0.saturating_sub(c), (b1 + p.ds - c).min(nq));
        let d = rows(c0, c1)?;
        if d.len() != (c1 - c0) * nr {
            return Err(Error::Invalid(format!(
                "sequence search: rows {c0}..{c1} came as {} values, expected {} × {nr}",
                d.len(),
                c1 - c0
            )));
        }
        let (enh, mins): (Vec<Vec<f32>>, Vec<f64>) = d
            .par_chunks(nr)
            .map(|col| {
                let e = if enhance { enhance_column(col, p.enhance_window) } else { col.to_vec() };
                let m = e.iter().fold(f64::INFINITY, |m, &v| m.min(v as f64));
                (e, m)
            })
            .unzip();
        drop(d);
        gmin = mins.into_iter().fold(gmin, f64::min);
        if let Some(g) = grid.as_deref() {
            for (row, &qi) in g.queries.iter().enumerate().filter(|(_, &qi)| qi >= b0 && qi < b1) {
                for (col, &ri) in g.references.iter().enumerate() {
                    grid_raw.push((row, col, enh[qi - c0][ri]));
                }
            }
        }
        let found: Vec<(usize, Found)> = (b0..b1)
            .into_par_iter()
            .filter(|&qi| qi >= c && qi - c + p.ds < nq)
            .map(|qi| {
                let cols: Vec<&[f32]> = (0..=p.ds).map(|k| enh[qi - c + k - c0].as_slice()).collect();
                (qi, search(&cols, p))
            })
            .collect();
        for (qi, f) in found {
            raw[qi] = Some(f);
        }
    }
    // without enhancement the costs are the distances themselves (≥ 0), and the score
    // best / second-best keeps its meaning as a ratio of distances
    let shift = if enhance { -gmin } else { 0.0 };
    if let Some(g) = grid {
        let nc = g.references.len();
        for (row, col, v) in grid_raw {
            g.values[row * nc + col] = (v as f64 + shift) as f32;
        }
    }
    let len = (p.ds + 1) as f64;
    let matches = raw
        .into_iter()
        .map(|f| {
            let (top, second) = f?;
            if top.is_empty() {
                return None;
            }
            let best = top[0].0 + len * shift;
            let second = second + len * shift;
            let score = if second.is_infinite() {
                0.0
            } else if second > 0.0 {
                best / second
            } else {
                1.0
            };
            let candidates = top.iter().map(|&(_, s, v)| (s + c * v / 100).min(nr - 1)).collect();
            Some(QueryMatch { candidates, confidence: 1.0 - score })
        })
        .collect();
    Ok(Output { matches, min_enhanced: gmin })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{bits, values, LENGTHS};

    /// The trie of OpenSeqSLAM's velocities at ds = 10 holds 33 of their 55 cells, and every
    /// velocity's chains, root to leaf, are its own cells in order — also for a velocity
    /// given twice, descending lists and one velocity.
    #[test]
    fn the_trie_holds_every_path_once() {
        let paths = |vs: &[usize], ds: usize| -> Vec<Vec<usize>> {
            vs.iter().map(|&v| (0..=ds).map(|k| k * 1000 + k * v / 100).collect()).collect()
        };
        for (vs, ds, cells) in [
            (&[80, 90, 100, 110, 120][..], 10, 33),
            (&[120, 110, 100, 90, 80][..], 10, 33),
            (&[100, 100, 90][..], 4, 1 + 4 + 4),
            (&[100][..], 3, 4),
        ] {
            let p = paths(vs, ds);
            let chains = trie(&p);
            assert_eq!(chains.iter().map(|c| c.cells.len()).sum::<usize>(), cells, "{vs:?}");
            for (i, want) in p.iter().enumerate() {
                let leaf = chains.iter().position(|c| c.ends.contains(&i)).unwrap();
                let mut got = Vec::new();
                let mut at = Some(leaf);
                while let Some(n) = at {
                    assert!(chains[n].parent.is_none_or(|p| p < n), "parents first");
                    got.splice(0..0, chains[n].cells.iter().copied());
                    at = chains[n].parent;
                }
                assert_eq!(&got, want, "{vs:?}: velocity {i}");
            }
        }
    }

    /// Every compiled copy of the trajectory sums, of the cheapest velocity and of the
    /// enhancement's interior gives the scalar copy's bits (the `multiversion!` promise), at
    /// lengths below, at and past the vector widths and both start groups; the sums are each
    /// velocity's own sum from zero, and the cheapest is the first smallest (ties, ∞ and NaN).
    #[test]
    fn every_isa_copy_gives_the_same_bits() {
        for len in LENGTHS {
            // five columns of len + 12 cells, one after another
            let cells: Vec<f64> = (0..5).flat_map(|k| values(len + 12, k)).map(|x| x as f64).collect();
            // three velocities' cells from the start of each column, two of them sharing three
            let paths: Vec<Vec<usize>> = [[5, 6, 7, 7, 8], [5, 6, 7, 8, 9], [5, 7, 8, 9, 10]]
                .iter()
                .map(|o| o.iter().enumerate().map(|(k, o)| k * (len + 12) + o).collect())
                .collect();
            let chains = trie(&paths);
            let own: Vec<u64> = paths
                .iter()
                .flat_map(|p| (0..len).map(|s| p.iter().fold(0.0f64, |a, &o| a + cells[o + s]).to_bits()))
                .collect();
            let run_sums = |isa: Isa, group: usize| {
                let (mut saved, mut sums) = (vec![0.0f64; chains.len() * group], vec![f64::NAN; 3 * len]);
                trajectory_sums_on(isa, &cells, &chains, len, group, &mut saved, &mut sums);
                sums.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            };
            // rows with ties (on a grid of halves), ∞ and NaN
            let sums: Vec<f64> = (0..3 * len)
                .map(|i| match i % 11 {
                    3 => f64::INFINITY,
                    7 => f64::NAN,
                    _ => ((i * 7919) % 5) as f64 * 0.5,
                })
                .collect();
            let run_cheapest = |isa: Isa| {
                let (mut cost, mut vel) = (vec![-1.0f64; len], vec![9usize; len]);
                cheapest_on(isa, &sums, &[90, 100, 80], len, &mut cost, &mut vel);
                (cost.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), vel)
            };
            let want_cheapest: (Vec<u64>, Vec<usize>) = (0..len)
                .map(|s| {
                    (0..3).fold((f64::INFINITY, 0), |(c, w), i| {
                        let a = sums[i * len + s];
                        if a < c {
                            (a, [90, 100, 80][i])
                        } else {
                            (c, w)
                        }
                    })
                })
                .map(|(c, w)| (c.to_bits(), w))
                .unzip();
            let d = values(len + 10, 9);
            let run_enhance = |isa: Isa| {
                let mut out = vec![f32::NAN; len];
                let flagged = enhance_interior_on(isa, &d, 5, &mut out);
                (bits(&out), flagged)
            };
            let enhanced = run_enhance(Isa::Scalar);
            assert_eq!(run_cheapest(Isa::Scalar), want_cheapest, "len {len}");
            for isa in Isa::available() {
                for group in [GROUP_AVX512, GROUP_OTHER] {
                    assert_eq!(run_sums(isa, group), own, "{}: group {group}, len {len}", isa.describe());
                }
                assert_eq!(run_cheapest(isa), want_cheapest, "{}: len {len}", isa.describe());
                assert_eq!(run_enhance(isa), enhanced, "{}: len {len}", isa.describe());
            }
        }
    }
}
