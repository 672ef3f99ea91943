//! Two independent computations at once: [`Tape::fork`] records them on two halves of
//! the threads, and the backward walk differentiates them the same way.
//!
//! Why: with one net per core, each op runs on its own core's caches with no hand-offs
//! between the threads inside it. On the 2-core Xeon (AVX-512F) the training step, forked
//! against not, in one process, ran 1.08–1.12× faster at the paper size and 1.07–1.08× at
//! the Nordland size, its sgemm calls at 82–83% of the reference's rate per thread against
//! 68–70% (README, "The CPU at the machine's limit").
//!
//! Every op's result is independent of its thread count, and a fork's nodes are
//! appended left branch first, so the tape, its values and its gradients are the same
//! bits as if the two had been recorded one after the other.

use super::sink::{accumulate, Sink};
use super::Param;
use super::{Node, Tape, Var};
use crate::error::Result;
use crate::tensor::{Backend, Tensor};
use rayon::ThreadPool;
use std::sync::Mutex;

/// The node ranges of one fork: the left branch `start..mid`, the right `mid..end`; no
/// node of one reads a var of the other.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Region {
    pub start: usize,
    pub mid: usize,
    pub end: usize,
}

/// A gradient that leaves a branch on the backward walk, applied after both branches.
pub(super) enum Held {
    Var(Var, Tensor),
    Param(Param, Tensor),
    Leaf(Var, Tensor),
}

impl Held {
    pub(super) fn apply(self, sink: &mut impl Sink) -> Result<()> {
        match self {
            Held::Var(v, g) => sink.var(v, g),
            Held::Param(p, g) => sink.param(&p, g),
            Held::Leaf(v, g) => {
                sink.leaf(v, g);
                Ok(())
            }
        }
    }
}

/// A branch's sink on the backward walk: its own vars (from `lo`) in `slots`, the rest held.
pub(super) struct BranchSink<'a> {
    pub lo: usize,
    pub slots: &'a mut [Option<Tensor>],
    pub held: Vec<Held>,
}

impl Sink for BranchSink<'_> {
    fn var(&mut self, v: Var, g: Tensor) -> Result<()> {
        match v.0.checked_sub(self.lo) {
            Some(i) => accumulate(&mut self.slots[i], g),
            None => {
                self.held.push(Held::Var(v, g));
                Ok(())
            }
        }
    }
    fn param(&mut self, p: &Param, g: Tensor) -> Result<()> {
        self.held.push(Held::Param(p.clone(), g));
        Ok(())
    }
    fn leaf(&mut self, v: Var, g: Tensor) {
        self.held.push(Held::Leaf(v, g));
    }
}

/// The two branch pools for a pool of `threads` (half of them each; `None` below two),
/// built on first use and kept for the process's life, one pair per size asked for.
fn pools(threads: usize) -> Option<&'static (ThreadPool, ThreadPool)> {
    static POOLS: Mutex<Vec<(usize, &'static (ThreadPool, ThreadPool))>> = Mutex::new(Vec::new());
    if threads < 2 {
        return None;
    }
    let mut all = POOLS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((_, p)) = all.iter().find(|(t, _)| *t == threads) {
        return Some(*p);
    }
    let build = |i: usize, n: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(n).thread_name(move |t| format!("loopgan-branch{i}-{t}")).build()
    };
    let half = threads / 2;
    let (Ok(l), Ok(r)) = (build(0, half), build(1, threads - half)) else { return None };
    let pair: &'static (ThreadPool, ThreadPool) = Box::leak(Box::new((l, r)));
    all.push((threads, pair));
    Some(pair)
}

/// The branch pools [`Tape::fork`] runs its branches in here, if it runs them at once: a
/// CPU tape that is not itself a branch, in a pool of two or more threads.
pub(super) fn branch_pools(backend: Backend, branch: bool) -> Option<&'static (ThreadPool, ThreadPool)> {
    (backend == Backend::Cpu && !branch).then(|| pools(rayon::current_num_threads())).flatten()
}

/// Runs `l` and `r` at once, each in one of `pools`, and returns both results.
pub(super) fn run_pair<A: Send, B: Send>(
    pools: &(ThreadPool, ThreadPool),
    l: impl FnOnce() -> A + Send,
    r: impl FnOnce() -> B + Send,
) -> (A, B) {
    let (pl, pr) = pools;
    let (lt, rt) = (pl.current_num_threads(), pr.current_num_threads());
    let total = lt + rt;
    rayon::join(
        || pl.install(|| crate::profile::in_branch(lt, total, l)),
        || pr.install(|| crate::profile::in_branch(rt, total, r)),
    )
}

impl Tape<'_> {
    /// How many forks ran their two branches at once (the others ran one after the other).
    pub fn forks(&self) -> usize {
        self.forks.len()
    }

    /// Records `left(tape)` then `right(tape)`, at once where it can (a CPU tape in a pool
    /// of two or more threads: each branch on half of them). The result is the same as recording
    /// the two one after the other — the same nodes in the same order, the same values,
    /// and on [`Tape::backward`] the same gradients, which are computed for the two
    /// branches at once as well.
    ///
    /// The branches must be independent: neither may read a var the other records (each
    /// only sees this tape's vars and its own). A branch that forks records its two parts
    /// one after the other.
    pub fn fork<L, R>(&mut self, left: L, right: R) -> Result<(Var, Var)>
    where
        L: FnOnce(&mut Tape) -> Result<Var> + Send,
        R: FnOnce(&mut Tape) -> Result<Var> + Send,
    {
        let Some(pools) = branch_pools(self.backend, self.branch) else {
            let l = left(self)?;
            return Ok((l, right(self)?));
        };
        let base = self.nodes.len();
        let (l, r, mut ln, mut rn) = {
            let parent: &[Node] = &self.nodes;
            let branch = || Tape {
                backend: self.backend,
                nodes: Vec::new(),
                leaf_grads: Vec::new(),
                forks: Vec::new(),
                base,
                parent,
                branch: true,
            };
            let (mut lt, mut rt) = (branch(), branch());
            let (l, r) = run_pair(pools, || left(&mut lt), || right(&mut rt));
            (l?, r?, lt.nodes, rt.nodes)
        };
        // the right branch's own vars follow the left branch's nodes
        let shift = ln.len();
        let moved = |v: &mut Var| {
            if v.0 >= base {
                v.0 += shift;
            }
        };
        for node in &mut rn {
            node.op.inputs_mut().into_iter().for_each(moved);
        }
        let mut r = r;
        moved(&mut r);
        let (mid, end) = (base + ln.len(), base + ln.len() + rn.len());
        self.nodes.append(&mut ln);
        self.nodes.append(&mut rn);
        self.forks.push(Region { start: base, mid, end });
        Ok((l, r))
    }
}
