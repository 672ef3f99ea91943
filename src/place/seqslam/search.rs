//! SeqSLAM's trajectory search (steps 4–5) for one query over its enhanced columns: the
//! velocities' sums walk a trie of their shared cells on the widest vector path, and each
//! start keeps its first cheapest velocity.

use super::Params;
use crate::cpu;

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
    // a lone query over a long map (`loopgan match`): its starts on every core; the queries of
    // a whole SeqSLAM run already are
    let split = cols.first().is_some_and(|c| c.len() >= PARALLEL_STARTS) && rayon::current_thread_index().is_none();
    search_split(cols, p, split)
}

/// [`search`] with its starts split across the threads (`split`) or not: the same result.
/// Called with `split` from inside a rayon task, a task stolen while it waits could re-enter
/// this thread's buffers: [`search`] splits only outside the pool.
#[doc(hidden)]
pub fn search_split(cols: &[&[f32]], p: &Params, split: bool) -> Found {
    SCRATCH.with(|s| search_in(cols, p, &mut s.borrow_mut(), split))
}

/// References from which [`search`] splits one query's starts across threads: at 1 000 000
/// the search takes ~12.5 ms on one core of the Zen 3.
const PARALLEL_STARTS: usize = 1 << 17;

/// [`search`]'s buffers, kept per thread: a query's costs and velocities are 16 bytes a
/// reference (448 KiB at 28 000), which the allocator would map and fault in afresh for
/// every query.
#[derive(Default)]
struct Scratch {
    cost: Vec<f64>,
    vel: Vec<usize>,
    blocks: BlockScratch,
}

/// The buffers of one run of blocks (one per thread when the starts are split).
#[derive(Default)]
struct BlockScratch {
    wide: Vec<f64>,
    acc: Vec<f64>,
    saved: Vec<f64>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
    static BLOCKS: std::cell::RefCell<BlockScratch> = std::cell::RefCell::default();
}

/// What every block of one query's search shares.
struct Plan<'a> {
    cols: &'a [&'a [f32]],
    nr: usize,
    lo: Vec<usize>,
    stride: usize,
    vmax: usize,
    /// The velocities whose trajectories fit: (v, starts, where each column's cells begin in `wide`).
    live: Vec<(usize, usize, Vec<usize>)>,
    vels: Vec<usize>,
    chains: Vec<Chain>,
    group: usize,
}

impl Plan<'_> {
    /// The starts `first..first + cost.len()` (a multiple of [`STARTS_PER_BLOCK`] from 0):
    /// each one's cheapest cost and velocity into `cost` and `vel`.
    fn blocks(&self, first: usize, cost: &mut [f64], vel: &mut [usize], b: &mut BlockScratch) {
        let nv = self.live.len();
        b.wide.resize(self.cols.len() * self.stride, 0.0);
        b.acc.resize(STARTS_PER_BLOCK * nv, 0.0);
        b.saved.resize(self.chains.len() * self.group, 0.0);
        let end = first + cost.len();
        for s0 in (first..end).step_by(STARTS_PER_BLOCK) {
            let s1 = (s0 + STARTS_PER_BLOCK).min(end);
            let len = s1 - s0;
            for (k, (w, col)) in b.wide.chunks_exact_mut(self.stride).zip(self.cols).enumerate() {
                widen(&col[self.lo[k] + s0..(k * self.vmax / 100 + s1).min(self.nr)], w);
            }
            // (a velocity's sums past its last start read stale cells of `wide`, then become ∞)
            trajectory_sums(&b.wide, &self.chains, len, self.group, &mut b.saved, &mut b.acc[..nv * len]);
            for (i, (_, valid, _)) in self.live.iter().enumerate() {
                let e = s1.min(*valid).max(s0) - s0;
                b.acc[i * len + e..(i + 1) * len].fill(f64::INFINITY);
            }
            cheapest(
                &b.acc[..nv * len],
                &self.vels,
                len,
                &mut cost[s0 - first..s1 - first],
                &mut vel[s0 - first..s1 - first],
            );
        }
    }
}

fn search_in(cols: &[&[f32]], p: &Params, s: &mut Scratch, split: bool) -> Found {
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
    let live: Vec<(usize, usize, Vec<usize>)> = p
        .velocities
        .iter()
        .filter(|&&v| p.ds * v / 100 < nr)
        .map(|&v| (v, nr - p.ds * v / 100, lo.iter().enumerate().map(|(k, l)| k * stride + k * v / 100 - l).collect()))
        .collect();
    let starts = live.iter().map(|l| l.1).max().unwrap_or(0);
    cost[starts..].fill(f64::INFINITY);
    // every velocity's sums of a block, one row each, from the trie of their cells
    let vels = live.iter().map(|l| l.0).collect::<Vec<usize>>();
    let chains = trie(&live.iter().map(|l| l.2.clone()).collect::<Vec<_>>());
    let group = if cpu::gemm::active_isa() == cpu::gemm::Isa::Avx512 { GROUP_AVX512 } else { GROUP_OTHER };
    let plan = Plan { cols, nr, lo, stride, vmax, live, vels, chains, group };
    if split {
        use rayon::prelude::*;
        // whole blocks per task, so each start is summed exactly as unsplit
        let threads = rayon::current_num_threads().max(1);
        let per = (starts.div_ceil(threads).div_ceil(STARTS_PER_BLOCK) * STARTS_PER_BLOCK).max(STARTS_PER_BLOCK);
        let (c, v) = (cost[..starts].par_chunks_mut(per), vel[..starts].par_chunks_mut(per));
        c.zip(v).enumerate().for_each(|(i, (c, v))| BLOCKS.with(|b| plan.blocks(i * per, c, v, &mut b.borrow_mut())));
    } else {
        plan.blocks(0, &mut cost[..starts], &mut vel[..starts], &mut s.blocks);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::gemm::Isa;
    use crate::cpu::simd::testing::{values, LENGTHS};

    /// Splitting one query's starts across threads changes nothing: the same starts, costs
    /// and velocities, on map lengths that split into uneven and single-block parts, with
    /// ties (repeated columns) and a velocity set whose trajectories do not all fit.
    #[test]
    fn a_split_search_is_the_search() {
        for (nr, ds, vels) in
            [(300_007, 9, vec![80, 90, 100, 110, 120]), (1_000, 4, vec![80, 100, 120]), (257, 10, vec![100, 2500])]
        {
            let cols: Vec<Vec<f32>> = (0..=ds)
                .map(|k| (0..nr).map(|i| (((i * 7919 + k * 104_729) % 1013) as f32) / 1013.0).collect())
                .collect();
            let refs: Vec<&[f32]> = cols.iter().map(Vec::as_slice).collect();
            let p = Params { ds, velocities: vels, k: 10, ..Params::default() };
            let one = search_split(&refs, &p, false);
            // 7 threads: uneven parts whatever the machine's core count
            let pool = rayon::ThreadPoolBuilder::new().num_threads(7).build().unwrap();
            let split = pool.install(|| search_split(&refs, &p, true));
            assert_eq!(one.0, split.0, "nr {nr}: the k best");
            assert_eq!(one.1.to_bits(), split.1.to_bits(), "nr {nr}: the second best");
            assert_eq!(one.0.len(), 10, "nr {nr}");
        }
    }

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

    /// Every compiled copy of the trajectory sums, of the cheapest velocity gives the scalar copy's bits (the `multiversion!` promise), at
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
            assert_eq!(run_cheapest(Isa::Scalar), want_cheapest, "len {len}");
            for isa in Isa::available() {
                for group in [GROUP_AVX512, GROUP_OTHER] {
                    assert_eq!(run_sums(isa, group), own, "{}: group {group}, len {len}", isa.describe());
                }
                assert_eq!(run_cheapest(isa), want_cheapest, "{}: len {len}", isa.describe());
            }
        }
    }
}
