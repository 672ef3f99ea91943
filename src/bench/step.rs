//! The whole model: one real training step ([`Trainer::train_step`], as `loopgan
//! train` runs it), inference (translate + describe), and memory over many steps.
//!
//! The data are random images in [−1, 1] of the configured size, `batch` per
//! domain, so every step sees the whole (synthetic) folder; speed does not depend
//! on the pixel values.

use super::timing::{median, sync};
use super::{memory, BenchConfig};
use crate::data::Domain;
use crate::error::Result;
use crate::infer;
use crate::nn::model::{Gan, ModelConfig};
use crate::tensor::{Backend, Tensor};
use crate::train::{TrainOptions, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// Steps run before the growth check's first reading, by default.
pub const GROWTH_WARMUP_STEPS: usize = 10;

/// Training-step speed.
#[derive(Clone, Debug, Serialize)]
pub struct TrainStep {
    /// Images per domain per step (the step reads `batch` A images and `batch` B images).
    pub batch: usize,
    /// Median seconds of one step after one warm-up step.
    pub seconds_per_step: f64,
    /// Seconds of that warm-up step: the model's first, which also allocates the optimizer
    /// state and every buffer the later steps reuse.
    pub first_step_seconds: f64,
    /// `batch / seconds_per_step`: images of one domain per second.
    pub images_per_s: f64,
    /// Floating-point operations of one step's convolutions and linear layers (2 per
    /// multiply-add), in units of 10⁹, as the ops declared them.
    pub gflop_per_step: f64,
    /// `gflop_per_step / seconds_per_step`: the step's effective rate.
    pub effective_gflops: f64,
    /// The step op by op, slowest first, over `reps` more steps with [`crate::profile`]
    /// recording (on the GPU every op waits for the device), then `other` (the tape,
    /// freeing intermediates, what no op scope covers).
    pub breakdown: Vec<OpShare>,
    /// Mean seconds of the profiled steps (the breakdown's total).
    pub profiled_seconds_per_step: f64,
    /// The process's CPU seconds per wall second over the profiled steps (of
    /// `threads` available; CPU runs): what the idle threads cost shows as the gap.
    pub profiled_cpu_use: Option<f64>,
    /// Threads of the CPU backend's pool.
    pub threads: usize,
    /// The sgemm calls inside the profiled steps (CPU runs; `None` on the GPU).
    pub gemm: Option<GemmShare>,
    /// The conv ops' passes between their GEMMs in the profiled steps, the most thread time
    /// first (CPU runs; empty on the GPU): with `gemm`, where the threads' time goes.
    pub passes: Vec<PassShare>,
    /// CPU runs: `reps` more steps, each held against the sgemm reference timed right after
    /// it, so that both see the machine in the same state (`None` on the GPU).
    pub paired: Option<Paired>,
}

/// Steps each held against sgemm 1024³ timed right after it (CPU runs; the best of
/// [`super::kernels::PROBE_CALLS`] calls), run after the timed, profiled and memory steps.
/// On a shared machine whose speed drifts within seconds, the ratio of neighbours is steadier
/// than a step's median against the run's best sgemm, which the fastest moment sets.
#[derive(Clone, Debug, Serialize)]
pub struct Paired {
    /// Seconds of each of these steps, in order.
    pub step_seconds: Vec<f64>,
    /// sgemm 1024³ GFLOP/s right after each of these steps, in order.
    pub sgemm_gflops: Vec<f64>,
    /// Each step's effective GFLOP/s (`gflop_per_step` over its seconds) over its
    /// neighbour's sgemm rate, in order.
    pub fractions: Vec<f64>,
    /// The median of `fractions`.
    pub median_fraction: f64,
}

/// How much of the CPU step is GEMM. Every FLOP the step counts is a GEMM FLOP, so its
/// effective rate is `thread_share` × `gflops_per_thread` × threads: it reaches a fraction
/// f of the sgemm reference only if the share times the calls' rate (as a fraction of the
/// reference's rate per thread) does.
#[derive(Clone, Debug, Serialize)]
pub struct GemmShare {
    /// The calls' thread time over the profiled steps' thread time (wall × threads).
    pub thread_share: f64,
    /// GFLOP/s per thread inside the calls.
    pub gflops_per_thread: f64,
    /// sgemm calls per step.
    pub calls_per_step: f64,
    /// The calls' GFLOP per step (2·m·n·k each): the step's own `gflop_per_step` on the CPU.
    pub gflop_per_step: f64,
    /// The same calls shape by shape, the most thread time first.
    pub shapes: Vec<GemmShapeShare>,
}

/// The sgemm calls of one shape in the profiled steps: which products run below the
/// reference's rate, and how much of the GEMM time they hold.
#[derive(Clone, Debug, Serialize)]
pub struct GemmShapeShare {
    /// The product's m, n, k, operand layout and threads (flattened into this object's keys).
    #[serde(flatten)]
    pub shape: crate::profile::GemmShape,
    /// Calls per step.
    pub calls_per_step: f64,
    /// Thread milliseconds per step (each call's wall time × its threads).
    pub thread_ms_per_step: f64,
    /// Fraction of all the calls' thread time.
    pub share_of_gemm: f64,
    /// GFLOP/s per thread inside these calls.
    pub gflops_per_thread: f64,
}

impl GemmShare {
    /// From the sgemm totals (and their `shapes`) of `steps` profiled steps that took
    /// `seconds` on `threads`.
    pub fn of(
        g: &crate::profile::GemmTotal,
        shapes: &[crate::profile::GemmShapeTotal],
        steps: usize,
        seconds: f64,
        threads: usize,
    ) -> Option<GemmShare> {
        let per_step = 1.0 / steps.max(1) as f64;
        (g.calls > 0 && g.thread_seconds > 0.0 && seconds > 0.0).then(|| GemmShare {
            thread_share: g.thread_seconds / (seconds * threads.max(1) as f64),
            gflops_per_thread: g.flops / g.thread_seconds / 1e9,
            calls_per_step: g.calls as f64 * per_step,
            gflop_per_step: g.flops * per_step / 1e9,
            shapes: shapes
                .iter()
                .map(|t| GemmShapeShare {
                    shape: t.shape,
                    calls_per_step: t.calls as f64 * per_step,
                    thread_ms_per_step: t.thread_seconds * per_step * 1e3,
                    share_of_gemm: t.thread_seconds / g.thread_seconds,
                    gflops_per_thread: if t.thread_seconds > 0.0 {
                        t.shape.flops() * t.calls as f64 / t.thread_seconds / 1e9
                    } else {
                        0.0
                    },
                })
                .collect(),
        })
    }
}

/// One pass of the CPU conv ops (`im2col`, `col2im`, `im2row`, `row2im`, the layout copies
/// around the grouped GEMMs, the weight gradient's partial sums, the bias) in the profiled
/// steps.
#[derive(Clone, Debug, Serialize)]
pub struct PassShare {
    /// The pass, as `cpu::conv` names it.
    pub pass: String,
    /// Calls per step.
    pub calls_per_step: f64,
    /// Thread milliseconds per step (each call's wall time × the threads it was given).
    pub thread_ms_per_step: f64,
    /// That over the profiled steps' thread time (wall × threads), as `GemmShare::thread_share`.
    pub share: f64,
}

impl PassShare {
    /// The passes of `steps` profiled steps that took `seconds` on `threads`.
    pub fn of(passes: &[crate::profile::PassTotal], steps: usize, seconds: f64, threads: usize) -> Vec<PassShare> {
        let per_step = 1.0 / steps.max(1) as f64;
        let thread_seconds = seconds * threads.max(1) as f64;
        if thread_seconds <= 0.0 {
            return Vec::new();
        }
        passes
            .iter()
            .map(|t| PassShare {
                pass: t.pass.to_string(),
                calls_per_step: t.calls as f64 * per_step,
                thread_ms_per_step: t.thread_seconds * per_step * 1e3,
                share: t.thread_seconds / thread_seconds,
            })
            .collect()
    }
}

/// One op's part of a training step.
#[derive(Clone, Debug, Serialize)]
pub struct OpShare {
    /// The op and direction (`conv2d_grad_weight`, `batch_norm2d_forward`, `adam`, …) or `other`.
    pub op: String,
    /// Milliseconds per step.
    pub ms_per_step: f64,
    /// Fraction of the profiled step.
    pub share: f64,
    /// Calls per step.
    pub calls_per_step: f64,
    /// GFLOP/s of the op's calls, for the GEMM-like ops; `None` for the others.
    pub gflops: Option<f64>,
    /// The process's CPU seconds per wall second while the op ran: how many threads it
    /// kept busy on average (a rayon thread waiting for work spins a little before it
    /// sleeps, so this is an upper bound); `None` where the CPU clock cannot be read.
    pub cpu_use: Option<f64>,
}

/// The breakdown rows of `totals` recorded over `steps` steps that took `seconds`.
/// `cpu_seconds`: the process's CPU time over the whole profiled run, for `other`'s CPU use.
fn breakdown(totals: &[crate::profile::OpTotal], steps: usize, seconds: f64, cpu_seconds: Option<f64>) -> Vec<OpShare> {
    let n = steps.max(1) as f64;
    let mut rows: Vec<OpShare> = totals
        .iter()
        .map(|t| OpShare {
            op: t.op.to_string(),
            ms_per_step: t.seconds / n * 1e3,
            share: t.seconds / seconds,
            calls_per_step: t.calls as f64 / n,
            gflops: (t.flops > 0.0).then(|| t.flops / t.seconds / 1e9),
            cpu_use: t.cpu_seconds.filter(|_| t.seconds > 0.0).map(|c| c / t.seconds),
        })
        .collect();
    let covered: f64 = totals.iter().map(|t| t.seconds).sum();
    let rest = (seconds - covered).max(0.0);
    let covered_cpu: Option<f64> = totals.iter().map(|t| t.cpu_seconds).sum();
    let rest_cpu = cpu_seconds.zip(covered_cpu).map(|(all, ops)| (all - ops).max(0.0));
    rows.push(OpShare {
        op: "other".into(),
        ms_per_step: rest / n * 1e3,
        share: rest / seconds,
        calls_per_step: 0.0,
        gflops: None,
        cpu_use: rest_cpu.filter(|_| rest > 0.0).map(|c| c / rest),
    });
    rows
}

/// Inference speed.
#[derive(Clone, Debug, Serialize)]
pub struct Inference {
    /// Images per call.
    pub batch: usize,
    /// Median milliseconds of one batch divided by `batch`: host images in, host descriptors out.
    pub ms_per_image: f64,
}

/// Memory readings at two points of a long run.
#[derive(Clone, Debug, Serialize)]
pub struct Growth {
    /// Steps before the first reading (`--memory-warmup`, default [`GROWTH_WARMUP_STEPS`]).
    pub warmup_steps: usize,
    /// Steps between the two readings (`--memory-steps`).
    pub steps: usize,
    pub rss_after_warmup_bytes: Option<u64>,
    pub rss_after_steps_bytes: Option<u64>,
    /// After minus before (may be negative).
    pub rss_growth_bytes: Option<i64>,
    pub gpu_pool_after_warmup_bytes: Option<u64>,
    pub gpu_pool_after_steps_bytes: Option<u64>,
    /// After minus before: 0 when the steady state creates no buffers.
    pub gpu_pool_growth_bytes: Option<i64>,
}

/// Memory of training. RSS values are the whole process's (on lavapipe that includes
/// the "device" buffers); `None` where `/proc/self/status` does not exist.
#[derive(Clone, Debug, Serialize)]
pub struct Memory {
    /// Peak resident bytes (`VmHWM`) over the timed training steps.
    pub rss_peak_bytes: Option<u64>,
    /// Whether the peak was reset after the warm-up step (`/proc/self/clear_refs`), so it
    /// covers the timed steps only; otherwise it is the process's peak so far.
    pub rss_peak_is_step_only: bool,
    /// Resident bytes (`VmRSS`) after the timed steps.
    pub rss_bytes: Option<u64>,
    /// Bytes of the GPU buffer pool after the timed steps (model, optimizer state and
    /// every intermediate of a step; the pool keeps buffers for reuse); `None` on the CPU.
    pub gpu_pool_bytes: Option<u64>,
    /// The pool's peak so far.
    pub gpu_pool_peak_bytes: Option<u64>,
    /// The growth check (`--memory-steps N`), `None` when skipped.
    pub growth: Option<Growth>,
}

fn random_domain(cfg: &ModelConfig, n: usize, seed: u64) -> Domain {
    let shape = cfg.image_shape();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let len = n * shape.iter().product::<usize>();
    Domain { data: (0..len).map(|_| rng.gen_range(-1.0f32..1.0)).collect(), n, shape }
}

fn diff(a: Option<u64>, b: Option<u64>) -> Option<i64> {
    Some(b? as i64 - a? as i64)
}

/// What [`train_and_infer`] measured.
pub struct Measured {
    pub train_step: TrainStep,
    pub inference: Inference,
    pub memory: Memory,
}

/// Builds the model on `backend` (seeded), times `reps` training steps after one warm-up
/// step, profiles `reps` more, reads memory, runs the growth check when `memory_steps` > 0,
/// on the CPU runs `reps` steps paired with the sgemm reference, then times inference with
/// the trained model. `progress` hears about each phase.
pub fn train_and_infer(cfg: &BenchConfig, backend: Backend, progress: &mut dyn FnMut(&str)) -> Result<Measured> {
    let BenchConfig { model, batch, reps, memory_steps, memory_warmup, seed } = *cfg;
    let gan = Gan::new(model, seed, backend)?;
    let (a, b) = (random_domain(&model, batch, seed ^ 0xA), random_domain(&model, batch, seed ^ 0xB));
    let options = TrainOptions { batch, seed, ..TrainOptions::default() };
    let mut trainer = Trainer::new(gan, a, b.clone(), options)?;

    progress(&format!("training step: 1 warm-up + {reps} timed"));
    let t = Instant::now();
    trainer.train_step()?;
    sync(backend)?;
    let first_step_seconds = t.elapsed().as_secs_f64();
    let step_only = memory::reset_peak();
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        trainer.train_step()?;
        sync(backend)?;
        times.push(t.elapsed().as_secs_f64());
    }
    let seconds_per_step = median(times);
    progress(&format!("training step: {reps} more, op by op"));
    let cpu0 = crate::profile::process_cpu_seconds();
    let (profiled, totals) = crate::profile::record(|| -> Result<f64> {
        let t = Instant::now();
        for _ in 0..reps.max(1) {
            trainer.train_step()?;
        }
        sync(backend)?;
        Ok(t.elapsed().as_secs_f64())
    });
    let profiled = profiled?;
    let profiled_cpu = cpu0.zip(crate::profile::process_cpu_seconds()).map(|(a, b)| b - a);
    let gemm = (backend == Backend::Cpu)
        .then(|| {
            GemmShare::of(
                &crate::profile::last_gemm_total(),
                &crate::profile::last_gemm_shapes(),
                reps,
                profiled,
                rayon::current_num_threads(),
            )
        })
        .flatten();
    let passes = PassShare::of(&crate::profile::last_passes(), reps, profiled, rayon::current_num_threads());
    let gflop_per_step = totals.iter().map(|t| t.flops).sum::<f64>() / reps.max(1) as f64 / 1e9;
    let pool = memory::gpu_pool(backend);
    let mut mem = Memory {
        rss_peak_bytes: memory::peak_rss_bytes(),
        rss_peak_is_step_only: step_only,
        rss_bytes: memory::rss_bytes(),
        gpu_pool_bytes: pool.map(|p| p.0),
        gpu_pool_peak_bytes: pool.map(|p| p.1),
        growth: None,
    };

    if memory_steps > 0 {
        progress(&format!("memory: {memory_warmup} warm-up steps + {memory_steps}"));
        for _ in 0..memory_warmup {
            trainer.train_step()?;
        }
        sync(backend)?;
        let (rss0, pool0) = (memory::rss_bytes(), memory::gpu_pool(backend).map(|p| p.0));
        for _ in 0..memory_steps {
            trainer.train_step()?;
        }
        sync(backend)?;
        let (rss1, pool1) = (memory::rss_bytes(), memory::gpu_pool(backend).map(|p| p.0));
        mem.growth = Some(Growth {
            warmup_steps: memory_warmup,
            steps: memory_steps,
            rss_after_warmup_bytes: rss0,
            rss_after_steps_bytes: rss1,
            rss_growth_bytes: diff(rss0, rss1),
            gpu_pool_after_warmup_bytes: pool0,
            gpu_pool_after_steps_bytes: pool1,
            gpu_pool_growth_bytes: diff(pool0, pool1),
        });
    }

    // after the memory readings, which the reference's operands would otherwise add to
    let paired = if backend == Backend::Cpu {
        progress(&format!("training step: {reps} more, each followed by sgemm 1024^3"));
        let (mut step_seconds, mut beside) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
        for _ in 0..reps.max(1) {
            let t = Instant::now();
            trainer.train_step()?;
            step_seconds.push(t.elapsed().as_secs_f64());
            beside.push(super::kernels::sgemm_now_gflops());
        }
        let fractions: Vec<f64> = step_seconds.iter().zip(&beside).map(|(s, g)| gflop_per_step / s / g).collect();
        Some(Paired { step_seconds, sgemm_gflops: beside, median_fraction: median(fractions.clone()), fractions })
    } else {
        None
    };

    progress(&format!("inference: translate (g_ba) + describe (d_a.fc1), batch {batch}"));
    let gan = &mut trainer.gan;
    let [c, h, w] = model.image_shape();
    let s = super::timing::median_seconds(backend, reps, || {
        let x = Tensor::new(&[batch, c, h, w], b.data.clone(), backend)?;
        let y = infer::translate(&mut gan.g_ba, x)?;
        infer::describe(&mut gan.d_a, y)?.to_vec().map(drop)
    })?;
    Ok(Measured {
        train_step: TrainStep {
            batch,
            seconds_per_step,
            first_step_seconds,
            images_per_s: batch as f64 / seconds_per_step,
            gflop_per_step,
            effective_gflops: gflop_per_step / seconds_per_step,
            breakdown: breakdown(&totals, reps, profiled, profiled_cpu),
            profiled_seconds_per_step: profiled / reps.max(1) as f64,
            profiled_cpu_use: profiled_cpu.filter(|_| profiled > 0.0).map(|c| c / profiled),
            threads: rayon::current_num_threads(),
            gemm,
            passes,
            paired,
        },
        inference: Inference { batch, ms_per_image: s * 1e3 / batch as f64 },
        memory: mem,
    })
}
