//! The process-wide wgpu context.
//!
//! Built once, on the first adapter in the order [`adapters`] lists them (discrete GPUs,
//! then integrated, then virtual, then any other such as Mesa's lavapipe on the CPU;
//! Vulkan first within each), or on the first whose name contains `LOOPGAN_ADAPTER`
//! (ignoring case).
//! Kernels are recorded into one open command encoder and submitted together
//! on [`GpuContext::flush`] or when a result is read back, so a whole training
//! step can be one submission. Buffers come from a pool keyed by size class;
//! a buffer dropped while commands are still being recorded returns to the
//! pool only after the next submission, so a later upload (which the queue
//! runs before the recorded commands) can never overwrite data they still read.

use crate::error::{Error, Result};
use bytemuck::Pod;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

/// One compute entry point of a WGSL file in `shaders/`.
#[derive(Clone, Copy, Debug)]
pub struct Kernel {
    /// File name, e.g. `conv2d.wgsl`; also the shader-module cache key.
    pub file: &'static str,
    pub source: &'static str,
    pub entry: &'static str,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Kind {
    Storage,
    /// Kernel-only workspace: never written by the queue, so reusable at once (see [`GpuContext::scratch`]).
    Scratch,
    Uniform,
    Staging,
}

impl Kind {
    fn usage(self) -> wgpu::BufferUsages {
        use wgpu::BufferUsages as U;
        match self {
            Kind::Storage | Kind::Scratch => U::STORAGE | U::COPY_SRC | U::COPY_DST,
            Kind::Uniform => U::UNIFORM | U::COPY_DST,
            Kind::Staging => U::MAP_READ | U::COPY_DST,
        }
    }
}

/// Rounds up to a size class: powers of two split into quarters (≤ 25% waste).
fn size_class(bytes: u64) -> u64 {
    let b = bytes.max(256);
    let p = 1u64 << (63 - b.leading_zeros());
    if p == b {
        return b;
    }
    let q = (p / 4).max(1);
    b.div_ceil(q) * q
}

#[derive(Default)]
struct State {
    encoder: Option<wgpu::CommandEncoder>,
    recorded: usize,
    deferred: Vec<(Kind, u64, wgpu::Buffer)>,
    pool: HashMap<(Kind, u64), Vec<wgpu::Buffer>>,
    allocated_bytes: u64,
    peak_bytes: u64,
}

/// The wgpu device, its queue and the caches around them.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    modules: Mutex<HashMap<&'static str, wgpu::ShaderModule>>,
    pipelines_built: std::sync::atomic::AtomicUsize,
    submissions: std::sync::atomic::AtomicUsize,
    pipelines: Mutex<HashMap<(&'static str, &'static str), Arc<wgpu::ComputePipeline>>>,
    state: Mutex<State>,
}

/// Submit automatically after this many recorded dispatches, to bound encoder size.
const MAX_RECORDED: usize = 4096;
/// wgpu's per-dimension workgroup-count limit.
pub const MAX_GROUPS: u32 = 65535;

/// An instance for `backends`, unless `WGPU_BACKEND` in the environment says otherwise.
fn instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    wgpu::Instance::new(desc.with_env())
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let t = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        _ => 3,
    };
    let b = match info.backend {
        wgpu::Backend::Vulkan => 0,
        wgpu::Backend::Metal | wgpu::Backend::Dx12 => 1,
        _ => 2,
    };
    (t, b)
}

/// Adapters of the primary backends (Vulkan, Metal, DX12), or of the others
/// (OpenGL) when there are none: lavapipe shows up under both Vulkan and GL,
/// and even creating a GL instance prints warnings on headless machines.
fn enumerate() -> Vec<wgpu::Adapter> {
    let mut all = pollster::block_on(instance(wgpu::Backends::PRIMARY).enumerate_adapters(wgpu::Backends::all()));
    if all.is_empty() {
        all = pollster::block_on(instance(wgpu::Backends::SECONDARY).enumerate_adapters(wgpu::Backends::all()));
    }
    all.sort_by_key(|a| rank(&a.get_info()));
    all
}

/// Gives the process a private `XDG_RUNTIME_DIR` (`$TMPDIR/loopgan-runtime-UID`, mode 0700)
/// when it has none or a missing one: Mesa's drivers print "error: XDG_RUNTIME_DIR is invalid
/// or not set in the environment." while probing window systems, which loopgan never draws
/// on, and a successful run should print no error line. A valid folder is left as it is.
///
/// The binary calls it first thing, before any thread starts: changing the environment while
/// other threads may read it is a data race.
pub fn quiet_window_system_probe() {
    let valid = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if valid {
        return;
    }
    // SAFETY: getuid has no preconditions and cannot fail
    let uid = unsafe { libc::getuid() };
    let dir = std::env::temp_dir().join(format!("loopgan-runtime-{uid}"));
    use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
    let made = std::fs::DirBuilder::new().recursive(true).mode(0o700).create(&dir).is_ok();
    let ours = std::fs::metadata(&dir).is_ok_and(|m| {
        use std::os::unix::fs::MetadataExt;
        m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0
    });
    if made && ours {
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

/// The adapters loopgan can use, in the order it prefers them.
pub fn adapters() -> Vec<wgpu::AdapterInfo> {
    enumerate().iter().map(|a| a.get_info()).collect()
}

fn build() -> Result<GpuContext> {
    let all = enumerate();
    let adapter = match std::env::var("LOOPGAN_ADAPTER") {
        Ok(want) if !want.is_empty() => {
            let names: Vec<String> = all.iter().map(|a| a.get_info().name).collect();
            let w = want.to_lowercase();
            all.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&w)).ok_or_else(|| Error::NoAdapter {
                detail: format!(" matching LOOPGAN_ADAPTER={want:?} (adapters: {names:?})"),
            })?
        }
        _ => all.into_iter().next().ok_or_else(|| Error::NoAdapter { detail: String::new() })?,
    };
    let info = adapter.get_info();
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("loopgan"),
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .map_err(|e| Error::Gpu(format!("requesting a device from {}: {e}", info.name)))?;
    Ok(GpuContext {
        device,
        queue,
        info,
        modules: Mutex::default(),
        pipelines_built: Default::default(),
        submissions: Default::default(),
        pipelines: Mutex::default(),
        state: Mutex::default(),
    })
}

static CONTEXT: OnceLock<Result<GpuContext>> = OnceLock::new();

/// The process-wide context, built on first use. No adapter is [`Error::NoAdapter`].
pub fn context() -> Result<&'static GpuContext> {
    CONTEXT
        .get_or_init(|| {
            let built = build();
            if built.is_ok() {
                crate::profile::set_gpu_sync(sync_context);
            }
            built
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// The profile's wait for the device (see [`crate::profile::set_gpu_sync`]).
fn sync_context() {
    if let Some(Ok(ctx)) = CONTEXT.get() {
        let _ = ctx.sync();
    }
}

/// A pooled storage buffer of `len` f32 values; returns to the pool on drop.
pub struct GpuBuffer {
    buffer: Option<wgpu::Buffer>,
    kind: Kind,
    class: u64,
    len: usize,
}

impl GpuBuffer {
    /// The wgpu buffer (at least `len·4` bytes).
    pub fn raw(&self) -> &wgpu::Buffer {
        self.buffer.as_ref().expect("live buffer")
    }
    /// Number of f32 values.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether it holds no values.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Drop for GpuBuffer {
    fn drop(&mut self) {
        if let (Some(b), Some(Ok(ctx))) = (self.buffer.take(), CONTEXT.get()) {
            ctx.release(self.kind, self.class, b);
        }
    }
}

impl GpuContext {
    /// Adapter name and backend, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`.
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    fn take(&self, kind: Kind, bytes: u64) -> (u64, wgpu::Buffer) {
        let class = size_class(bytes);
        let mut st = self.state.lock().unwrap();
        if let Some(b) = st.pool.get_mut(&(kind, class)).and_then(|v| v.pop()) {
            return (class, b);
        }
        st.allocated_bytes += class;
        st.peak_bytes = st.peak_bytes.max(st.allocated_bytes);
        drop(st);
        let b = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: class,
            usage: kind.usage(),
            mapped_at_creation: false,
        });
        (class, b)
    }

    fn release(&self, kind: Kind, class: u64, b: wgpu::Buffer) {
        let mut st = self.state.lock().unwrap();
        if st.encoder.is_some() && kind != Kind::Scratch {
            st.deferred.push((kind, class, b));
        } else {
            st.pool.entry((kind, class)).or_default().push(b);
        }
    }

    /// An uninitialised buffer of `len` f32 values (every kernel writes all of its output).
    pub fn alloc(&self, len: usize) -> GpuBuffer {
        let (class, b) = self.take(Kind::Storage, (len as u64 * 4).max(4));
        GpuBuffer { buffer: Some(b), kind: Kind::Storage, class, len }
    }

    /// An uninitialised workspace buffer of `len` f32 values for data that only kernels
    /// write and read (im2col operands, split-K partials). Commands run in recording
    /// order and the queue never writes it, so when dropped it is reusable at once, even
    /// by later commands of the same submission: a step's workspace is the largest one
    /// op needs, not the sum. Never pass it to [`GpuContext::upload`]-style queue writes.
    pub fn scratch(&self, len: usize) -> GpuBuffer {
        let (class, b) = self.take(Kind::Scratch, (len as u64 * 4).max(4));
        GpuBuffer { buffer: Some(b), kind: Kind::Scratch, class, len }
    }

    /// A buffer of `len` zeros.
    pub fn zeros(&self, len: usize) -> GpuBuffer {
        let buf = self.alloc(len);
        self.with_encoder(|enc| enc.clear_buffer(buf.raw(), 0, None));
        buf
    }

    /// Copies host data into a new buffer.
    pub fn upload(&self, data: &[f32]) -> GpuBuffer {
        let buf = self.alloc(data.len());
        if !data.is_empty() {
            self.queue.write_buffer(buf.raw(), 0, bytemuck::cast_slice(data));
        }
        buf
    }

    /// A new buffer holding a copy of `src`.
    pub fn copy(&self, src: &GpuBuffer) -> GpuBuffer {
        let dst = self.alloc(src.len());
        if !src.is_empty() {
            self.with_encoder(|enc| enc.copy_buffer_to_buffer(src.raw(), 0, dst.raw(), 0, src.len() as u64 * 4));
        }
        dst
    }

    /// A new buffer holding the spans `(buffer, first value, values)` one after another
    /// (buffer-to-buffer copies recorded in the open encoder).
    pub fn gather(&self, spans: &[(&GpuBuffer, usize, usize)]) -> GpuBuffer {
        let dst = self.alloc(spans.iter().map(|s| s.2).sum());
        let mut at = 0u64;
        self.with_encoder(|enc| {
            for &(src, first, len) in spans {
                if len > 0 {
                    enc.copy_buffer_to_buffer(src.raw(), first as u64 * 4, dst.raw(), at, len as u64 * 4);
                }
                at += len as u64 * 4;
            }
        });
        dst
    }

    /// Submits everything recorded, then reads `buf` back.
    pub fn download(&self, buf: &GpuBuffer) -> Result<Vec<f32>> {
        Ok(self.download_many(&[buf])?.pop().unwrap_or_default())
    }

    /// Submits everything recorded, then reads all of `bufs` back with one submission
    /// and one wait (a training step reads its loss scalars this way).
    pub fn download_many(&self, bufs: &[&GpuBuffer]) -> Result<Vec<Vec<f32>>> {
        let total: u64 = bufs.iter().map(|b| b.len() as u64 * 4).sum();
        if total == 0 {
            return Ok(bufs.iter().map(|_| Vec::new()).collect());
        }
        let (class, staging) = self.take(Kind::Staging, total);
        let mut offset = 0;
        for b in bufs {
            let bytes = b.len() as u64 * 4;
            if bytes > 0 {
                self.with_encoder(|enc| enc.copy_buffer_to_buffer(b.raw(), 0, &staging, offset, bytes));
            }
            offset += bytes;
        }
        self.flush();
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, 0..total, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Gpu(format!("waiting for the GPU: {e}")))?;
        rx.recv()
            .map_err(|_| Error::Gpu("buffer mapping was dropped".into()))?
            .map_err(|e| Error::Gpu(format!("mapping a result buffer: {e}")))?;
        let all: Vec<f32> = {
            let view =
                staging.get_mapped_range(0..total).map_err(|e| Error::Gpu(format!("reading a result buffer: {e}")))?;
            bytemuck::cast_slice::<u8, f32>(&view).to_vec()
        };
        staging.unmap();
        self.release(Kind::Staging, class, staging);
        let mut out = Vec::with_capacity(bufs.len());
        let mut at = 0;
        for b in bufs {
            out.push(all[at..at + b.len()].to_vec());
            at += b.len();
        }
        Ok(out)
    }

    /// Submits the recorded commands (if any) and recycles buffers released meanwhile.
    pub fn flush(&self) {
        let mut st = self.state.lock().unwrap();
        if let Some(enc) = st.encoder.take() {
            st.recorded = 0;
            // submit under the lock: encoders must reach the queue in the order they were
            // taken, or a later read-back could run before the kernels it reads
            self.queue.submit(Some(enc.finish()));
            self.submissions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let deferred = std::mem::take(&mut st.deferred);
            for (k, c, b) in deferred {
                st.pool.entry((k, c)).or_default().push(b);
            }
        }
    }

    /// Submits and waits until the device is idle (benchmarks stop the clock after this).
    pub fn sync(&self) -> Result<()> {
        self.flush();
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(format!("waiting for the GPU: {e}")))
    }

    /// How many command buffers have been submitted (a training step should be one).
    pub fn submissions(&self) -> usize {
        self.submissions.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// How many compute pipelines have been built (each kernel once per process).
    pub fn pipelines_built(&self) -> usize {
        self.pipelines_built.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Bytes of device buffers created so far and not freed (the pool keeps them): (now, peak).
    pub fn memory(&self) -> (u64, u64) {
        let st = self.state.lock().unwrap();
        (st.allocated_bytes, st.peak_bytes)
    }

    fn with_encoder<R>(&self, f: impl FnOnce(&mut wgpu::CommandEncoder) -> R) -> R {
        let mut st = self.state.lock().unwrap();
        let enc = st.encoder.get_or_insert_with(|| self.device.create_command_encoder(&Default::default()));
        let r = f(enc);
        st.recorded += 1;
        let full = st.recorded >= MAX_RECORDED;
        drop(st);
        if full {
            self.flush();
        }
        r
    }

    fn pipeline(&self, k: &Kernel) -> Arc<wgpu::ComputePipeline> {
        let key = (k.file, k.entry);
        if let Some(p) = self.pipelines.lock().unwrap().get(&key) {
            return p.clone();
        }
        // the module lock serialises building, so two threads never build one pipeline twice
        let mut modules = self.modules.lock().unwrap();
        if let Some(p) = self.pipelines.lock().unwrap().get(&key) {
            return p.clone();
        }
        let module = modules.entry(k.file).or_insert_with(|| {
            self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(k.file),
                source: wgpu::ShaderSource::Wgsl(k.source.into()),
            })
        });
        let p = Arc::new(self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(k.entry),
            layout: None,
            module,
            entry_point: Some(k.entry),
            compilation_options: Default::default(),
            cache: None,
        }));
        drop(modules);
        self.pipelines_built.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.pipelines.lock().unwrap().insert(key, p.clone());
        p
    }

    /// Records one dispatch of `k` with `params` at binding 0 and `bindings` (binding index,
    /// buffer) for exactly the storage buffers the entry point uses.
    pub fn launch<P: Pod>(&self, k: &Kernel, params: &P, bindings: &[(u32, &GpuBuffer)], groups: [u32; 3]) {
        if groups.contains(&0) {
            return;
        }
        let pipeline = self.pipeline(k);
        let bytes = bytemuck::bytes_of(params);
        let (uclass, uniform) = self.take(Kind::Uniform, bytes.len() as u64);
        self.queue.write_buffer(&uniform, 0, bytes);
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &uniform,
                offset: 0,
                size: wgpu::BufferSize::new(bytes.len() as u64),
            }),
        }];
        for (i, b) in bindings {
            entries.push(wgpu::BindGroupEntry {
                binding: *i,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: b.raw(),
                    offset: 0,
                    size: wgpu::BufferSize::new(b.len().max(1) as u64 * 4),
                }),
            });
        }
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(k.entry),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        self.with_encoder(|enc| {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(k.entry), timestamp_writes: None });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
        });
        self.release(Kind::Uniform, uclass, uniform);
    }
}

/// Splits `total` workgroups along x into (x, z) with x ≤ 65535; kernels index
/// `gid.x + gid.z·groups_x·wg_x`.
pub fn split_groups(total: usize) -> (u32, u32) {
    let total = total.max(1);
    let x = total.min(MAX_GROUPS as usize);
    (x as u32, total.div_ceil(x) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_classes_cover_and_waste_little() {
        for b in [1u64, 255, 256, 257, 1000, 4096, 4097, 1 << 20, (1 << 20) + 1, 123_456_789] {
            let c = size_class(b);
            assert!(c >= b && c >= 256, "{b} -> {c}");
            assert!(c <= (b.max(256) * 5).div_ceil(4), "{b} -> {c} wastes over 25%");
            assert_eq!(c % 4, 0);
        }
    }
}
