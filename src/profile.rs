//! Where a piece of work spends its time, op by op: `loopgan bench`'s breakdown of
//! the real training step.
//!
//! Every function of [`crate::ops`] opens a [`scope`] named after its op and direction
//! (`conv2d_grad_weight`, `batch_norm2d_forward`, `adam`, …). While recording is off
//! (always, except inside [`record`]) a scope costs one relaxed atomic load. While it is
//! on, the outermost scope of the calling thread adds its wall time, the process's CPU time
//! over it (all threads: how busy the op kept the pool), its call and the
//! FLOPs it declared to its op's total; a scope inside another one (an op built from
//! ops) is counted in the outer one only. On the GPU backend a scope waits for the device
//! before its clock stops, so every op is timed alone (slower than the submitted step,
//! which overlaps nothing on lavapipe anyway).
//!
//! Apart from the ops, every CPU sgemm call is metered ([`gemm_scope`]): its thread time
//! and FLOPs, whichever op ran it, so a report can say how much of the step is GEMM and at
//! what rate (the step's effective rate is the product of the two), and shape by shape
//! ([`last_gemm_shapes`]) which calls fall short of the reference's rate. The conv ops'
//! passes between their GEMMs (im2col, col2im, the layout copies, …) are metered the same
//! way ([`pass_scope`], [`last_passes`]): the thread time of what is neither GEMM nor idle.

use crate::backend::Backend;
use serde::Serialize;
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;
use std::time::Instant;

static RECORDING: AtomicBool = AtomicBool::new(false);
/// Waits for the GPU; installed by the GPU context when it is made (the profile sits below
/// the GPU layer, so the layer above hands it the wait rather than the profile reaching up).
static GPU_SYNC: std::sync::OnceLock<fn()> = std::sync::OnceLock::new();

/// Installs the wait a GPU scope runs before its clock stops (once; later calls are ignored).
pub fn set_gpu_sync(sync: fn()) {
    let _ = GPU_SYNC.set(sync);
}
static TOTALS: Mutex<Vec<OpTotal>> = Mutex::new(Vec::new());
static LAST_GEMM: Mutex<GemmTotal> = Mutex::new(GemmTotal::ZERO);
static GEMM_SHAPES: Mutex<Vec<GemmShapeTotal>> = Mutex::new(Vec::new());
static LAST_GEMM_SHAPES: Mutex<Vec<GemmShapeTotal>> = Mutex::new(Vec::new());
static PASSES: Mutex<Vec<PassTotal>> = Mutex::new(Vec::new());
static LAST_PASSES: Mutex<Vec<PassTotal>> = Mutex::new(Vec::new());

thread_local! {
    static DEPTH: Cell<usize> = const { Cell::new(0) };
    /// Inside a branch of [`crate::tape::Tape::fork`]: (the branch's threads, both branches').
    static BRANCH: Cell<Option<(usize, usize)>> = const { Cell::new(None) };
}

/// Runs `f` as one branch of a fork, on `threads` of the `total` threads the two branches
/// share: its ops' scopes then count their share of the machine, not the wall clock,
/// since the other branch's ops run at the same time.
pub(crate) fn in_branch<T>(threads: usize, total: usize, f: impl FnOnce() -> T) -> T {
    let before = BRANCH.with(|b| b.replace(Some((threads, total))));
    let out = f();
    BRANCH.with(|b| b.set(before));
    out
}

/// The CPU clock a scope reads: the process's, or in a branch the thread's (its pool's
/// other threads, on machines with more than two, counted as busy as it is).
fn scope_cpu_seconds() -> Option<f64> {
    match BRANCH.with(Cell::get) {
        Some((threads, _)) => thread_cpu_seconds().map(|c| c * threads as f64),
        None => process_cpu_seconds(),
    }
}

/// One op's totals over the recorded work.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct OpTotal {
    /// The op and direction, as the `ops` function names it.
    pub op: &'static str,
    /// Wall seconds spent in it; a call inside a fork's branch, which shares the machine
    /// with the other branch, counts its wall time × its share of the threads, so the ops'
    /// seconds add up to no more than the work's wall time.
    pub seconds: f64,
    /// CPU seconds of the whole process (every thread) while it ran — inside a branch, of
    /// its own threads; `None` where the CPU clock cannot be read.
    pub cpu_seconds: Option<f64>,
    /// Calls.
    pub calls: u64,
    /// Floating-point operations declared by the calls (2 per multiply-add; 0 for
    /// memory-bound ops).
    pub flops: f64,
}

/// The CPU sgemm calls' totals over the recorded work, inside whatever op ran them: how
/// much of the work is GEMM, and at what rate.
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct GemmTotal {
    /// Wall seconds of each call times the threads it was given, summed: the thread time
    /// the calls held (a call given 2 threads holds both for its whole wall time).
    pub thread_seconds: f64,
    /// Calls counted.
    pub calls: u64,
    /// 2·m·n·k summed over the calls.
    pub flops: f64,
}

impl GemmTotal {
    const ZERO: GemmTotal = GemmTotal { thread_seconds: 0.0, calls: 0, flops: 0.0 };
}

/// One sgemm call shape: `c[m, n] = op(a)·op(b)` with `k` terms, on `threads` threads.
#[derive(Clone, Copy, Debug, Serialize, PartialEq, Eq)]
pub struct GemmShape {
    /// Rows of `c`.
    pub m: usize,
    /// Columns of `c`.
    pub n: usize,
    /// Terms of each sum.
    pub k: usize,
    /// The operands as the caller stored them: `a·b`, `aT·b`, `a·bT` or `aT·bT` (`T`: the
    /// operand is stored transposed).
    pub layout: &'static str,
    /// Threads the call was given.
    pub threads: usize,
}

impl GemmShape {
    /// The `layout` name of operands stored transposed or not.
    pub fn layout_of(a_t: bool, b_t: bool) -> &'static str {
        match (a_t, b_t) {
            (false, false) => "a·b",
            (true, false) => "aT·b",
            (false, true) => "a·bT",
            (true, true) => "aT·bT",
        }
    }

    /// 2·m·n·k.
    pub fn flops(&self) -> f64 {
        2.0 * (self.m * self.n * self.k) as f64
    }
}

/// The recorded calls of one [`GemmShape`].
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct GemmShapeTotal {
    /// The shape.
    pub shape: GemmShape,
    /// Wall seconds of each call times its threads, summed.
    pub thread_seconds: f64,
    /// Calls.
    pub calls: u64,
}

/// An open sgemm call (see [`gemm_scope`]); it records when dropped.
pub struct GemmScope {
    start: Option<(Instant, GemmShape)>,
}

/// Opens a scope for one sgemm call of `shape`; counted in [`last_gemm_total`] and
/// [`last_gemm_shapes`] when recording is on, else free but for one atomic load.
pub fn gemm_scope(shape: GemmShape) -> GemmScope {
    GemmScope { start: RECORDING.load(Ordering::Relaxed).then(|| (Instant::now(), shape)) }
}

impl Drop for GemmScope {
    fn drop(&mut self) {
        let Some((start, shape)) = self.start else { return };
        let s = start.elapsed().as_secs_f64() * shape.threads.max(1) as f64;
        // the totals are the shapes' sums (taken in `record`): one list, one lock
        let mut shapes = GEMM_SHAPES.lock().unwrap_or_else(|e| e.into_inner());
        match shapes.iter_mut().find(|t| t.shape == shape) {
            Some(t) => {
                t.thread_seconds += s;
                t.calls += 1;
            }
            None => shapes.push(GemmShapeTotal { shape, thread_seconds: s, calls: 1 }),
        }
    }
}

/// The sgemm totals of the last [`record`] (zero before the first).
pub fn last_gemm_total() -> GemmTotal {
    *LAST_GEMM.lock().unwrap_or_else(|e| e.into_inner())
}

/// The sgemm calls of the last [`record`] shape by shape, the most thread time first (empty
/// before the first); they add up to [`last_gemm_total`].
pub fn last_gemm_shapes() -> Vec<GemmShapeTotal> {
    LAST_GEMM_SHAPES.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// The recorded calls of one named pass of the CPU conv ops (`im2col`, `col2im`, …).
#[derive(Clone, Copy, Debug, Serialize, PartialEq)]
pub struct PassTotal {
    /// The pass, as `cpu::conv` names it.
    pub pass: &'static str,
    /// Wall seconds of each call times the threads it was given, summed.
    pub thread_seconds: f64,
    /// Calls.
    pub calls: u64,
}

/// An open pass (see [`pass_scope`]); it records when dropped.
pub struct PassScope {
    start: Option<(Instant, &'static str, usize)>,
}

/// Opens a scope for one call of the CPU pass `pass` given `threads()` threads (1 inside a
/// group that already has its thread, else the pool's); counted in [`last_passes`] when
/// recording is on, else free but for one atomic load (`threads` is not called).
pub fn pass_scope(pass: &'static str, threads: impl FnOnce() -> usize) -> PassScope {
    PassScope { start: RECORDING.load(Ordering::Relaxed).then(|| (Instant::now(), pass, threads())) }
}

impl Drop for PassScope {
    fn drop(&mut self) {
        let Some((start, pass, threads)) = self.start else { return };
        let s = start.elapsed().as_secs_f64() * threads.max(1) as f64;
        let mut passes = PASSES.lock().unwrap_or_else(|e| e.into_inner());
        match passes.iter_mut().find(|t| t.pass == pass) {
            Some(t) => {
                t.thread_seconds += s;
                t.calls += 1;
            }
            None => passes.push(PassTotal { pass, thread_seconds: s, calls: 1 }),
        }
    }
}

/// The CPU conv passes of the last [`record`], the most thread time first (empty before
/// the first, and on the GPU).
pub fn last_passes() -> Vec<PassTotal> {
    LAST_PASSES.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// An open scope; it records when dropped.
pub struct Scope {
    op: &'static str,
    backend: Backend,
    flops: f64,
    /// Whether this scope raised the thread's depth (recording was on when it opened).
    counted: bool,
    /// Set for the outermost scope: its wall clock and the process's CPU clock.
    start: Option<(Instant, Option<f64>)>,
}

/// CPU seconds used by the whole process so far (every thread), where the OS says.
pub fn process_cpu_seconds() -> Option<f64> {
    #[cfg(unix)]
    {
        cpu_clock_seconds(libc::CLOCK_PROCESS_CPUTIME_ID)
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// CPU seconds used by the calling thread so far, where the OS says.
fn thread_cpu_seconds() -> Option<f64> {
    #[cfg(unix)]
    {
        cpu_clock_seconds(libc::CLOCK_THREAD_CPUTIME_ID)
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// The CPU clock `clock` in seconds.
#[cfg(unix)]
fn cpu_clock_seconds(clock: libc::clockid_t) -> Option<f64> {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer
    let rc = unsafe { libc::clock_gettime(clock, &mut t) };
    (rc == 0).then_some(t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9)
}

/// Opens a scope for `op` running on `backend`.
pub fn scope(op: &'static str, backend: Backend) -> Scope {
    scope_flops(op, backend, 0.0)
}

/// Opens a scope for `op` that performs `flops` floating-point operations.
pub fn scope_flops(op: &'static str, backend: Backend, flops: f64) -> Scope {
    let counted = RECORDING.load(Ordering::Relaxed);
    let start = if counted {
        DEPTH.with(|d| {
            d.set(d.get() + 1);
            (d.get() == 1).then(|| (Instant::now(), scope_cpu_seconds()))
        })
    } else {
        None
    };
    Scope { op, backend, flops, counted, start }
}

impl Drop for Scope {
    fn drop(&mut self) {
        if !self.counted {
            return;
        }
        DEPTH.with(|d| d.set(d.get() - 1));
        let Some((start, cpu0)) = self.start else { return };
        if !RECORDING.load(Ordering::Relaxed) {
            return;
        }
        if self.backend == Backend::Gpu {
            if let Some(sync) = GPU_SYNC.get() {
                sync();
            }
        }
        let share = BRANCH.with(Cell::get).map_or(1.0, |(threads, total)| threads as f64 / total.max(1) as f64);
        let s = start.elapsed().as_secs_f64() * share;
        let cpu = cpu0.zip(scope_cpu_seconds()).map(|(a, b)| b - a);
        let mut t = TOTALS.lock().unwrap_or_else(|e| e.into_inner());
        match t.iter_mut().find(|o| o.op == self.op) {
            Some(o) => {
                o.seconds += s;
                o.cpu_seconds = o.cpu_seconds.zip(cpu).map(|(a, b)| a + b);
                o.calls += 1;
                o.flops += self.flops;
            }
            None => t.push(OpTotal { op: self.op, seconds: s, cpu_seconds: cpu, calls: 1, flops: self.flops }),
        }
    }
}

/// Runs `f` with recording on and returns its result and the ops' totals, slowest first;
/// the sgemm calls' totals are kept for [`last_gemm_total`] and [`last_gemm_shapes`], the
/// conv passes' for [`last_passes`].
/// Recording is process-wide: other threads' ops during `f` are counted too.
pub fn record<T>(f: impl FnOnce() -> T) -> (T, Vec<OpTotal>) {
    TOTALS.lock().unwrap_or_else(|e| e.into_inner()).clear();
    GEMM_SHAPES.lock().unwrap_or_else(|e| e.into_inner()).clear();
    PASSES.lock().unwrap_or_else(|e| e.into_inner()).clear();
    RECORDING.store(true, Ordering::SeqCst);
    let out = f();
    RECORDING.store(false, Ordering::SeqCst);
    let mut passes = std::mem::take(&mut *PASSES.lock().unwrap_or_else(|e| e.into_inner()));
    passes.sort_by(|a, b| b.thread_seconds.total_cmp(&a.thread_seconds));
    *LAST_PASSES.lock().unwrap_or_else(|e| e.into_inner()) = passes;
    let mut shapes = std::mem::take(&mut *GEMM_SHAPES.lock().unwrap_or_else(|e| e.into_inner()));
    shapes.sort_by(|a, b| b.thread_seconds.total_cmp(&a.thread_seconds));
    *LAST_GEMM.lock().unwrap_or_else(|e| e.into_inner()) = shapes.iter().fold(GemmTotal::ZERO, |g, t| GemmTotal {
        thread_seconds: g.thread_seconds + t.thread_seconds,
        calls: g.calls + t.calls,
        flops: g.flops + t.shape.flops() * t.calls as f64,
    });
    *LAST_GEMM_SHAPES.lock().unwrap_or_else(|e| e.into_inner()) = shapes;
    let mut t = std::mem::take(&mut *TOTALS.lock().unwrap_or_else(|e| e.into_inner()));
    t.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
    (out, t)
}
