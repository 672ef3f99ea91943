//! `loopgan bench`: speed and memory of one backend at the model's shapes. Machines
//! are shared and noisy and their CPUs differ, so its figures compare only side by side
//! within one run, as ratios (on the CPU, against the sgemm reference it measures too).
//!
//! One [`Run`] per backend holds:
//! - every kernel of the model ([`shapes::model_kernels`]: conv2d and
//!   conv_transpose2d forward / input gradient / weight gradient, batch norm in
//!   training mode forward / backward, leaky ReLU forward / backward, fc1 forward /
//!   gradients), each distinct shape once, timed through [`crate::ops`], with
//!   GFLOP/s or GB/s; on the CPU also the sgemm reference at 1024³;
//! - one real training step ([`crate::train::Trainer::train_step`]) on random images;
//! - inference: translate with `g_ba`, describe with `d_a.fc1`, per image, batched;
//! - memory: peak resident memory of a training step, the GPU pool's size, and with
//!   `memory_steps` > 0 the readings after a warm-up and after that many more steps.
//!
//! Every time is the median of `reps` runs after one warm-up run; GPU timings wait
//! for the device before the clock stops. The training step and memory come first,
//! while the process holds nothing else, then inference, then the kernels.

pub mod kernels;
pub mod machine;
pub mod memory;
pub mod shapes;
pub mod step;
pub mod timing;

pub use kernels::KernelTiming;
pub use machine::MachineShare;
pub use step::{Growth, Inference, Memory, OpShare, TrainStep, GROWTH_WARMUP_STEPS};

use crate::error::{Error, Result};
use crate::gpu;
use crate::nn::model::ModelConfig;
use crate::tensor::Backend;
use serde::Serialize;
use std::fmt::Write;

/// What to benchmark.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BenchConfig {
    /// The model's sizes (the kernels' shapes follow from them).
    #[serde(flatten)]
    pub model: ModelConfig,
    /// Images per domain in a training step; images per inference call; N of every kernel.
    pub batch: usize,
    /// Timed runs of everything (the median is reported), after one warm-up run.
    pub reps: usize,
    /// Steps of the growth check after its warm-up; 0 skips it.
    pub memory_steps: usize,
    /// Steps of the growth check before its first reading.
    pub memory_warmup: usize,
    /// Seeds the weights and the random images.
    pub seed: u64,
}

impl Default for BenchConfig {
    /// The paper's model (3×64×64, base 64, F 512) at batch 16, 5 reps, no growth check.
    fn default() -> Self {
        BenchConfig {
            model: ModelConfig::without_place_head(3, (64, 64), 64, 512),
            batch: 16,
            reps: 5,
            memory_steps: 0,
            memory_warmup: GROWTH_WARMUP_STEPS,
            seed: 1,
        }
    }
}

impl BenchConfig {
    /// Checks the model, batch ≥ 1 (and enough values per channel for enc4's batch norm)
    /// and reps ≥ 1.
    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        let m = &self.model;
        if self.batch == 0 || self.reps == 0 {
            return Err(Error::Invalid("--batch and --reps must be at least 1".into()));
        }
        if self.batch * (m.image_height / 16) * (m.image_width / 16) < 2 {
            return Err(Error::Invalid(format!(
                "batch {} at {}x{} leaves one value per channel for enc4's batch norm \
                 (training mode needs two); use --batch 2 or more",
                self.batch, m.image_width, m.image_height
            )));
        }
        Ok(())
    }
}

/// Everything measured on one backend.
#[derive(Clone, Debug, Serialize)]
pub struct Run {
    /// `cpu` or `gpu`.
    pub backend: String,
    /// The wgpu adapter's name and API, or the CPU with its rayon threads.
    pub adapter: String,
    pub config: BenchConfig,
    /// Kernels in model order (convs, batch norm, activations, fc1), then `sgemm` on the CPU.
    pub kernels: Vec<KernelTiming>,
    pub train_step: TrainStep,
    pub inference: Inference,
    pub memory: Memory,
    /// The CPU and its sgemm paths (CPU runs only; `None` on the GPU).
    pub cpu: Option<CpuInfo>,
    /// What else the machine did during the whole run (Linux; `None` elsewhere).
    pub machine: Option<MachineShare>,
}

/// The machine behind a CPU run: what to name with every figure.
#[derive(Clone, Debug, Serialize)]
pub struct CpuInfo {
    /// `/proc/cpuinfo`'s model name, when there is one.
    pub model: Option<String>,
    pub threads: usize,
    /// The sgemm path the run used (`AVX-512F`, `AVX2+FMA`, `scalar`).
    pub sgemm_isa: String,
    /// sgemm 1024³ GFLOP/s on that path, all threads: the best reading of the run —
    /// `sgemm_runs_gflops` (the better of them is the `sgemm` kernel row) and the paired
    /// steps' neighbours (`train_step.paired`) — the reference the step is held against.
    /// On a machine whose speed drifts, a reading from a fast moment makes the fractions
    /// lower, never higher.
    pub sgemm_gflops: f64,
    /// The same measured before the training step and after the kernels: on a shared
    /// machine one figure alone can catch a slow moment.
    pub sgemm_runs_gflops: Vec<f64>,
    /// sgemm 1024³ GFLOP/s on every SIMD path this CPU has, fastest path last.
    pub sgemm_by_isa: Vec<IsaRate>,
    /// The training step's effective GFLOP/s as a fraction of `sgemm_gflops`.
    pub step_fraction_of_sgemm: f64,
    /// The step's sgemm calls' GFLOP/s per thread as a fraction of the reference's
    /// (`sgemm_gflops / threads`); see [`step::GemmShare`].
    pub gemm_fraction_of_sgemm: Option<f64>,
}

/// One sgemm path's rate.
#[derive(Clone, Debug, Serialize)]
pub struct IsaRate {
    pub isa: String,
    pub gflops: f64,
}

/// The `--json` document: one run per backend, in the order they ran.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub runs: Vec<Run>,
}

/// The CPU's model name from `/proc/cpuinfo`, when there is one.
fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("model name"))?;
    Some(line.split_once(':')?.1.trim().to_string())
}

/// How a run names its backend: the adapter (`llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`)
/// or `cpu (2 rayon threads, <CPU model>)`. No GPU adapter is [`Error::NoAdapter`].
pub fn adapter_description(backend: Backend) -> Result<String> {
    Ok(match backend {
        Backend::Gpu => gpu::context()?.adapter_name(),
        Backend::Cpu => {
            let threads = rayon::current_num_threads();
            let isa = crate::cpu::gemm::active_isa().describe();
            match cpu_model() {
                Some(m) => format!("cpu ({threads} rayon threads, {m}, sgemm {isa})"),
                None => format!("cpu ({threads} rayon threads, sgemm {isa})"),
            }
        }
    })
}

/// Runs the whole benchmark on `backend`; `progress` hears what is being timed.
pub fn run(cfg: &BenchConfig, backend: Backend, progress: &mut dyn FnMut(&str)) -> Result<Run> {
    cfg.validate()?;
    let start = machine::Reading::now();
    let adapter = adapter_description(backend)?;
    let sgemm_before = if backend == Backend::Cpu {
        progress(&format!("sgemm {0}x{0}x{0} (before the step)", kernels::SGEMM_SIZE));
        Some(kernels::time_sgemm(cfg.reps)?)
    } else {
        None
    };
    let m = step::train_and_infer(cfg, backend, progress)?;
    let mut kernels = Vec::new();
    for k in shapes::model_kernels(&cfg.model, cfg.batch) {
        progress(&format!("kernels: {} ({})", k.op.describe(), k.layers.join(", ")));
        kernels.extend(kernels::time_shape(&k, backend, cfg.reps)?);
    }
    let mut cpu = None;
    if backend == Backend::Cpu {
        use crate::cpu::gemm::{active_isa, Isa};
        progress(&format!("sgemm {0}x{0}x{0}", kernels::SGEMM_SIZE));
        let after = kernels::time_sgemm(cfg.reps)?;
        let runs: Vec<KernelTiming> = sgemm_before.into_iter().chain([after]).collect();
        let sgemm_runs_gflops: Vec<f64> = runs.iter().map(|k| k.gflops.unwrap_or(0.0)).collect();
        let active = runs.into_iter().max_by(|a, b| a.gflops.unwrap_or(0.0).total_cmp(&b.gflops.unwrap_or(0.0)));
        let active = active.expect("at least the run after the kernels");
        let paired = m.train_step.paired.as_ref().map(|p| p.sgemm_gflops.as_slice()).unwrap_or_default();
        let sgemm_gflops = paired.iter().fold(active.gflops.unwrap_or(0.0), |a, &b| a.max(b));
        let threads = rayon::current_num_threads();
        let mut sgemm_by_isa = Vec::new();
        for isa in Isa::available().into_iter().filter(|&i| i != Isa::Scalar) {
            let g = if isa == active_isa() {
                sgemm_gflops
            } else {
                progress(&format!("sgemm {0}x{0}x{0} on the {1} path", kernels::SGEMM_SIZE, isa.describe()));
                kernels::time_sgemm_isa(isa, cfg.reps)?.gflops.unwrap_or(0.0)
            };
            sgemm_by_isa.push(IsaRate { isa: isa.describe().into(), gflops: g });
        }
        kernels.push(active);
        cpu = Some(CpuInfo {
            model: cpu_model(),
            threads,
            sgemm_isa: active_isa().describe().into(),
            sgemm_gflops,
            sgemm_runs_gflops,
            sgemm_by_isa,
            step_fraction_of_sgemm: m.train_step.effective_gflops / sgemm_gflops,
            gemm_fraction_of_sgemm: m
                .train_step
                .gemm
                .as_ref()
                .map(|g| g.gflops_per_thread * threads as f64 / sgemm_gflops),
        });
    }
    let machine = start.zip(machine::Reading::now()).and_then(|(a, b)| a.share_until(&b));
    Ok(Run {
        backend: backend.to_string(),
        adapter,
        config: *cfg,
        kernels,
        train_step: m.train_step,
        inference: m.inference,
        memory: m.memory,
        cpu,
        machine,
    })
}

fn mib(b: Option<u64>) -> String {
    b.map_or("n/a".into(), |b| format!("{:.1} MiB", b as f64 / (1 << 20) as f64))
}

fn signed_mib(b: Option<i64>) -> String {
    b.map_or("n/a".into(), |b| format!("{:+.1} MiB", b as f64 / (1 << 20) as f64))
}

/// A rate with two decimals, or four below 0.1 (tiny shapes on a GPU are launch-bound).
fn rate(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| if v < 0.1 { format!("{v:.4}") } else { format!("{v:.2}") })
}

impl Run {
    /// The human-readable table `loopgan bench` prints.
    pub fn table(&self) -> String {
        let c = &self.config;
        let m = &c.model;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "== {}: {}\nmodel {}x{}x{} (C x H x W), base {}, F {}, batch {}; median of {} after 1 warm-up",
            self.backend,
            self.adapter,
            m.image_channels,
            m.image_height,
            m.image_width,
            m.base_channels,
            m.feature_dim,
            c.batch,
            c.reps
        );
        if let Some(share) = &self.machine {
            let _ = writeln!(s, "{}", share.describe());
        }
        let shape_w = self.kernels.iter().map(|k| k.shape.len()).max().unwrap_or(5).max(5);
        let layer_w = self.kernels.iter().map(|k| k.layers.join(",").len()).max().unwrap_or(6).max(6);
        let _ = writeln!(
            s,
            "{:<28}  {:<shape_w$}  {:<layer_w$}  {:>10}  {:>9}  {:>8}",
            "kernel", "shape", "layers", "ms", "GFLOP/s", "GB/s"
        );
        for k in &self.kernels {
            let _ = writeln!(
                s,
                "{:<28}  {:<shape_w$}  {:<layer_w$}  {:>10.4}  {:>9}  {:>8}",
                k.name,
                k.shape,
                k.layers.join(","),
                k.ms,
                rate(k.gflops),
                rate(k.gbps)
            );
        }
        let t = &self.train_step;
        let _ = writeln!(
            s,
            "train step: {:.4} s/step, {:.2} images/s (batch {} per domain / s per step); \
             {:.1} GFLOP/step, effective {:.1} GFLOP/s; the first step {:.3} s",
            t.seconds_per_step, t.images_per_s, t.batch, t.gflop_per_step, t.effective_gflops, t.first_step_seconds
        );
        if let Some(c) = &self.cpu {
            let paths: Vec<String> = c.sgemm_by_isa.iter().map(|r| format!("{} {:.1}", r.isa, r.gflops)).collect();
            let _ = writeln!(
                s,
                "cpu: {}, {} threads; sgemm 1024^3 on the {} path {:.1} GFLOP/s (the run's best reading: \
                 {} before and after{}; paths: {}); the step runs at {:.0}% of it",
                c.model.as_deref().unwrap_or("unknown model"),
                c.threads,
                c.sgemm_isa,
                c.sgemm_gflops,
                c.sgemm_runs_gflops.iter().map(|g| format!("{g:.1}")).collect::<Vec<_>>().join(" and "),
                if t.paired.is_some() { ", or one of the paired readings below" } else { "" },
                paths.join(", "),
                100.0 * c.step_fraction_of_sgemm
            );
            if let Some(p) = &t.paired {
                let list = |v: &[f64], k: f64| v.iter().map(|g| format!("{:.0}", g * k)).collect::<Vec<_>>().join(", ");
                let _ = writeln!(
                    s,
                    "paired: {} more steps, each against sgemm 1024^3 timed right after it (best of {} calls: {} \
                     GFLOP/s): {}% (median {:.0}%)",
                    p.fractions.len(),
                    kernels::PROBE_CALLS,
                    list(&p.sgemm_gflops, 1.0),
                    list(&p.fractions, 100.0),
                    100.0 * p.median_fraction
                );
            }
            if let (Some(g), Some(f)) = (&t.gemm, c.gemm_fraction_of_sgemm) {
                let _ = writeln!(
                    s,
                    "GEMM in the profiled steps: {:.0} sgemm calls/step, {:.1} GFLOP/step, {:.0}% of the \
                     threads' time at {:.1} GFLOP/s a thread ({:.0}% of the reference's {:.1}); their product, \
                     {:.0}%, is the profiled steps' fraction of the reference",
                    g.calls_per_step,
                    g.gflop_per_step,
                    100.0 * g.thread_share,
                    g.gflops_per_thread,
                    100.0 * f,
                    c.sgemm_gflops / c.threads as f64,
                    100.0 * g.thread_share * f
                );
                let per_thread = c.sgemm_gflops / c.threads as f64;
                let _ = writeln!(
                    s,
                    "GEMM shape by shape (the most thread time first; the rate against the reference's per thread):"
                );
                let _ = writeln!(
                    s,
                    "  {:>6} {:>6} {:>6}  {:<6} {:>7} {:>10} {:>14} {:>6} {:>17} {:>8}",
                    "m",
                    "n",
                    "k",
                    "layout",
                    "threads",
                    "calls/step",
                    "thread ms/step",
                    "share",
                    "GFLOP/s a thread",
                    "of ref"
                );
                for r in &g.shapes {
                    let _ = writeln!(
                        s,
                        "  {:>6} {:>6} {:>6}  {:<6} {:>7} {:>10.1} {:>14.2} {:>5.1}% {:>17.1} {:>7.0}%",
                        r.shape.m,
                        r.shape.n,
                        r.shape.k,
                        r.shape.layout,
                        r.shape.threads,
                        r.calls_per_step,
                        r.thread_ms_per_step,
                        100.0 * r.share_of_gemm,
                        r.gflops_per_thread,
                        100.0 * r.gflops_per_thread / per_thread
                    );
                }
                if !t.passes.is_empty() {
                    let list: Vec<String> = t
                        .passes
                        .iter()
                        .map(|p| format!("{} {:.1} ms ({:.1}%)", p.pass, p.thread_ms_per_step, 100.0 * p.share))
                        .collect();
                    let copies: f64 = t.passes.iter().map(|p| p.share).sum();
                    let _ = writeln!(
                        s,
                        "conv passes between the GEMMs (thread ms/step, share of the threads' time): {}; \
                         {:.0}% in all, so GEMM + passes {:.0}% (the rest: the other ops, the tape, idle threads)",
                        list.join(", "),
                        100.0 * copies,
                        100.0 * (copies + g.thread_share)
                    );
                }
            }
        }
        let _ = writeln!(
            s,
            "step by op ({} profiled steps, {:.4} s/step{}{}):",
            c.reps,
            t.profiled_seconds_per_step,
            match t.profiled_cpu_use {
                Some(u) => format!(", CPU use {u:.2} of {} threads", t.threads),
                None => String::new(),
            },
            if self.backend == "gpu" { ", every op waiting for the device" } else { "" }
        );
        let _ = writeln!(
            s,
            "  {:<30} {:>10} {:>7} {:>9} {:>9} {:>8}",
            "op", "ms/step", "share", "calls", "GFLOP/s", "CPU use"
        );
        for o in &t.breakdown {
            let _ = writeln!(
                s,
                "  {:<30} {:>10.2} {:>6.1}% {:>9.0} {:>9} {:>8}",
                o.op,
                o.ms_per_step,
                100.0 * o.share,
                o.calls_per_step,
                rate(o.gflops),
                o.cpu_use.map_or("-".to_string(), |u| format!("{u:.2}"))
            );
        }
        let _ = writeln!(
            s,
            "inference (translate g_ba + describe d_a.fc1, batch {}): {:.3} ms/image",
            self.inference.batch, self.inference.ms_per_image
        );
        let mem = &self.memory;
        let _ = write!(
            s,
            "memory: peak RSS {} ({}), RSS {}",
            mib(mem.rss_peak_bytes),
            if mem.rss_peak_is_step_only { "timed steps" } else { "process so far" },
            mib(mem.rss_bytes)
        );
        if mem.gpu_pool_bytes.is_some() {
            let _ = write!(s, ", GPU pool {}", mib(mem.gpu_pool_bytes));
        }
        s.push('\n');
        if let Some(g) = &mem.growth {
            let _ = write!(
                s,
                "growth over {} steps after {} warm-up: RSS {} -> {} ({})",
                g.steps,
                g.warmup_steps,
                mib(g.rss_after_warmup_bytes),
                mib(g.rss_after_steps_bytes),
                signed_mib(g.rss_growth_bytes)
            );
            if g.gpu_pool_after_steps_bytes.is_some() {
                let _ = write!(
                    s,
                    ", GPU pool {} -> {} ({} bytes)",
                    mib(g.gpu_pool_after_warmup_bytes),
                    mib(g.gpu_pool_after_steps_bytes),
                    g.gpu_pool_growth_bytes.map_or("n/a".into(), |b| format!("{b:+}"))
                );
            }
            s.push('\n');
        }
        s
    }
}
