//! Two independent computations at once: [`Tape::fork`] records them on two halves of
//! the threads, and the backward walk differentiates them the same way.
//!
//! Why: with one net per core, each op runs on its own thread's caches with no
//! hand-offs between the threads inside it. Two generators' (and discriminators')
//! forward and backward at the paper size ran 1.21× faster that way than one after the
//! other on both threads, 1.23× at the Nordland size (Xeon, AVX-512F, 2 cores; README).
//!
//! Every op's result is independent of its thread count, and a fork's nodes are
//! appended left branch first, so the tape, its values and its gradients are the same
//! bits as if the two had been recorded one after the other.

use super::backward::{accumulate, Sink};
use super::{Node, Tape, Var};
use crate::error::Result;
use crate::nn::param::Param;
use crate::tensor::{Backend, Tensor};
use rayon::ThreadPool;
use std::sync::OnceLock;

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

/// The two branch pools (half of the global pool's threads each), or `None` with fewer
/// than two threads. Built on first use.
fn pools() -> Option<&'static (ThreadPool, ThreadPool)> {
    static POOLS: OnceLock<Option<(ThreadPool, ThreadPool)>> = OnceLock::new();
    POOLS
        .get_or_init(|| {
            let threads = rayon::current_num_threads();
            let build = |i: usize, n: usize| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .thread_name(move |t| format!("loopgan-branch{i}-{t}"))
                    .build()
            };
            let half = threads / 2;
            match (threads >= 2).then(|| (build(0, half), build(1, threads - half))) {
                Some((Ok(l), Ok(r))) => Some((l, r)),
                _ => None,
            }
        })
        .as_ref()
}

/// Whether [`Tape::fork`] runs its branches at once here: a CPU tape that is not itself a
/// branch, with at least two threads.
fn parallel(backend: Backend, branch: bool) -> bool {
    backend == Backend::Cpu && !branch && rayon::current_num_threads() >= 2 && pools().is_some()
}

/// Runs `l` and `r` at once, each in its own branch pool, and returns both results.
pub(super) fn run_pair<A: Send, B: Send>(l: impl FnOnce() -> A + Send, r: impl FnOnce() -> B + Send) -> (A, B) {
    let (pl, pr) = pools().expect("run_pair is only reached where `parallel` held");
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

    /// Records `left(tape)` then `right(tape)`, at once where it can (a CPU tape with two
    /// or more threads: each branch on half of them). The result is the same as recording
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
        if !parallel(self.backend, self.branch) {
            let l = left(self)?;
            return Ok((l, right(self)?));
        }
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
            let (l, r) = run_pair(|| left(&mut lt), || right(&mut rt));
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
