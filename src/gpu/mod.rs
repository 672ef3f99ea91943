//! The wgpu backend: one context per process (adapter choice, pipeline cache,
//! buffer pool, the open command encoder) and one launcher per shader family.

pub mod augment;
pub mod batch_norm;
pub mod context;
pub mod conv;
pub mod cosine;
pub mod cross_entropy;
pub mod difference;
pub mod elementwise;
pub mod gemm;
pub mod l2_normalize;
pub mod leaky_relu;
pub mod linear;
pub mod loss;
pub mod multi_similarity;
pub mod optim;
pub mod patch_norm;
pub mod reduce;
pub mod upsample;

pub use context::{adapters, context, quiet_window_system_probe, GpuBuffer, GpuContext, Kernel};
