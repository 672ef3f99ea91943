//! Tensors: a shape and f32 storage that lives on one backend.
//!
//! Moving between backends is always explicit ([`Tensor::to_backend`]); an op
//! given tensors from two backends is an error, never a silent copy.

use crate::error::{shape_err, Error, Result};
use crate::gpu::{self, GpuBuffer};

pub use crate::backend::Backend;

/// The values of a tensor, row-major.
pub enum Storage {
    Cpu(Vec<f32>),
    Gpu(GpuBuffer),
}

/// An f32 tensor, row-major (NCHW for images).
pub struct Tensor {
    shape: Vec<usize>,
    storage: Storage,
}

impl Clone for Tensor {
    /// A deep copy on the same backend.
    fn clone(&self) -> Self {
        let storage = match &self.storage {
            Storage::Cpu(v) => Storage::Cpu(copy_cpu(v)),
            Storage::Gpu(b) => Storage::Gpu(gpu::context().expect("a GPU tensor implies a context").copy(b)),
        };
        Tensor { shape: self.shape.clone(), storage }
    }
}

/// A copy of `v` in a buffer from [`crate::cpu::pool`] (a fresh allocation of a large block
/// would page-fault it in, and its free hand it back to the OS).
fn copy_cpu(v: &[f32]) -> Vec<f32> {
    let mut w = crate::cpu::pool::take(v.len());
    w.copy_from_slice(v);
    w
}

impl Drop for Tensor {
    /// A CPU tensor's buffer goes to [`crate::cpu::pool`] for the next output of its size.
    fn drop(&mut self) {
        if let Storage::Cpu(v) = &mut self.storage {
            crate::cpu::pool::recycle(std::mem::take(v));
        }
    }
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tensor({:?}, {})", self.shape, self.backend())
    }
}

impl Tensor {
    /// A CPU tensor from values; `data.len()` must equal the product of `shape`.
    pub fn from_vec(shape: &[usize], data: Vec<f32>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return shape_err("tensor", format!("shape {shape:?} needs {n} values, got {}", data.len()));
        }
        Ok(Tensor { shape: shape.to_vec(), storage: Storage::Cpu(data) })
    }

    /// Values on `backend`.
    pub fn new(shape: &[usize], data: Vec<f32>, backend: Backend) -> Result<Self> {
        let t = Tensor::from_vec(shape, data)?;
        match backend {
            Backend::Cpu => Ok(t),
            Backend::Gpu => t.to_backend(backend),
        }
    }

    /// Zeros on `backend`.
    pub fn zeros(shape: &[usize], backend: Backend) -> Result<Self> {
        let n = shape.iter().product();
        let storage = match backend {
            Backend::Cpu => {
                // written, not calloc'd: untouched calloc pages map the shared zero page, so
                // a long-lived tensor updated in place (Adam's moments) would take a read
                // fault and then a copy-on-write fault with a TLB flush per page (at the
                // paper's size the first step spent seconds there)
                let mut v = Vec::with_capacity(n);
                v.resize(n, 0.0);
                Storage::Cpu(v)
            }
            Backend::Gpu => Storage::Gpu(gpu::context()?.zeros(n)),
        };
        Ok(Tensor { shape: shape.to_vec(), storage })
    }

    pub(crate) fn from_gpu(shape: Vec<usize>, buf: GpuBuffer) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), buf.len());
        Tensor { shape, storage: Storage::Gpu(buf) }
    }

    pub(crate) fn from_cpu(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), data.len());
        Tensor { shape, storage: Storage::Cpu(data) }
    }

    /// The shape, outermost dimension first.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of values.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// Where the values live.
    pub fn backend(&self) -> Backend {
        match self.storage {
            Storage::Cpu(_) => Backend::Cpu,
            Storage::Gpu(_) => Backend::Gpu,
        }
    }

    /// The storage.
    pub fn storage(&self) -> &Storage {
        &self.storage
    }

    pub(crate) fn storage_mut(&mut self) -> &mut Storage {
        &mut self.storage
    }

    /// The values if on the CPU.
    pub fn cpu_data(&self) -> Option<&[f32]> {
        match &self.storage {
            Storage::Cpu(v) => Some(v),
            Storage::Gpu(_) => None,
        }
    }

    /// The buffer if on the GPU.
    pub fn gpu_buffer(&self) -> Option<&GpuBuffer> {
        match &self.storage {
            Storage::Gpu(b) => Some(b),
            Storage::Cpu(_) => None,
        }
    }

    /// Copies the values to the host (downloading from the GPU: submits pending work).
    pub fn to_vec(&self) -> Result<Vec<f32>> {
        match &self.storage {
            Storage::Cpu(v) => Ok(v.clone()),
            Storage::Gpu(b) => gpu::context()?.download(b),
        }
    }

    /// Copies several tensors to the host; GPU tensors come back in one submission.
    pub fn to_vec_many(ts: &[&Tensor]) -> Result<Vec<Vec<f32>>> {
        let gpu: Vec<&GpuBuffer> = ts.iter().filter_map(|t| t.gpu_buffer()).collect();
        let mut downloaded = if gpu.is_empty() { Vec::new() } else { gpu::context()?.download_many(&gpu)? }.into_iter();
        ts.iter()
            .map(|t| match &t.storage {
                Storage::Cpu(v) => Ok(v.clone()),
                Storage::Gpu(_) => Ok(downloaded.next().expect("one download per GPU tensor")),
            })
            .collect()
    }

    /// This tensor on `backend` (a copy; the same values).
    pub fn to_backend(&self, backend: Backend) -> Result<Tensor> {
        let storage = match (&self.storage, backend) {
            (Storage::Cpu(v), Backend::Cpu) => Storage::Cpu(copy_cpu(v)),
            (Storage::Cpu(v), Backend::Gpu) => Storage::Gpu(gpu::context()?.upload(v)),
            (Storage::Gpu(_), Backend::Cpu) => Storage::Cpu(self.to_vec()?),
            (Storage::Gpu(b), Backend::Gpu) => Storage::Gpu(gpu::context()?.copy(b)),
        };
        Ok(Tensor { shape: self.shape.clone(), storage })
    }

    /// The single value of a one-element tensor (e.g. a loss `[]`); downloads from the GPU.
    pub fn item(&self) -> Result<f32> {
        if self.numel() != 1 {
            return shape_err("item", format!("tensor of shape {:?} has {} values, not one", self.shape, self.numel()));
        }
        Ok(self.to_vec()?[0])
    }

    /// The same values under another shape with as many elements.
    pub fn reshape(self, shape: &[usize]) -> Result<Tensor> {
        if shape.iter().product::<usize>() != self.numel() {
            return shape_err("reshape", format!("cannot view {:?} as {shape:?}", self.shape));
        }
        let mut this = self;
        let storage = std::mem::replace(&mut this.storage, Storage::Cpu(Vec::new()));
        Ok(Tensor { shape: shape.to_vec(), storage })
    }
}

impl Tensor {
    /// Values per row (per item of the outermost dimension).
    fn row_len(&self) -> usize {
        self.shape.get(1..).map_or(1, |s| s.iter().product())
    }

    /// Concatenates rows along the outermost dimension: each part is (tensor, first row,
    /// rows); every tensor has the same inner shape and backend. `[Σ rows, …]`, a copy
    /// (on the GPU, buffer-to-buffer copies in the open encoder: nothing is read back).
    pub fn gather_rows(parts: &[(&Tensor, usize, usize)]) -> Result<Tensor> {
        let Some(&(first, _, _)) = parts.first() else {
            return shape_err("gather_rows", "no parts");
        };
        let inner = first.shape.get(1..).unwrap_or(&[]).to_vec();
        let named: Vec<(&str, &Tensor)> = parts.iter().map(|p| ("part", p.0)).collect();
        let backend = common_backend("gather_rows", &named)?;
        for &(t, r0, n) in parts {
            if t.shape.get(1..).unwrap_or(&[]) != inner.as_slice() || r0 + n > t.shape.first().copied().unwrap_or(1) {
                return shape_err(
                    "gather_rows",
                    format!("rows {r0}..{} of {:?} do not fit rows of {inner:?}", r0 + n, t.shape),
                );
            }
        }
        let rows: usize = parts.iter().map(|p| p.2).sum();
        let len = first.row_len();
        let mut shape = vec![rows];
        shape.extend(&inner);
        let storage = match backend {
            Backend::Cpu => {
                let mut v = Vec::with_capacity(rows * len);
                for &(t, r0, n) in parts {
                    v.extend_from_slice(&t.cpu_data().expect("cpu")[r0 * len..(r0 + n) * len]);
                }
                Storage::Cpu(v)
            }
            Backend::Gpu => {
                let spans: Vec<(&GpuBuffer, usize, usize)> =
                    parts.iter().map(|&(t, r0, n)| (t.gpu_buffer().expect("gpu"), r0 * len, n * len)).collect();
                Storage::Gpu(gpu::context()?.gather(&spans))
            }
        };
        Ok(Tensor { shape, storage })
    }
}

/// The one backend all `tensors` share, or [`Error::BackendMismatch`] naming them.
pub fn common_backend(op: &'static str, tensors: &[(&str, &Tensor)]) -> Result<Backend> {
    let first = tensors.first().map_or(Backend::Cpu, |t| t.1.backend());
    if tensors.iter().all(|t| t.1.backend() == first) {
        return Ok(first);
    }
    let detail = tensors.iter().map(|(n, t)| format!("{n} on {}", t.backend())).collect::<Vec<_>>().join(", ");
    Err(Error::BackendMismatch { op, detail })
}
