//! The CPU reference backend: plain functions over slices, parallel with rayon.
//!
//! These functions define what every op means; the GPU kernels are tested
//! against them, and they are in turn tested against the direct f64 loops of
//! [`direct`] and finite differences.

pub mod augment;
pub mod batch_norm;
pub mod conv;
pub mod cross_entropy;
pub mod difference;
pub mod difference_u8;
pub mod direct;
pub mod direct_contrastive;
pub mod direct_image;
pub mod elementwise;
pub mod gemm;
pub mod l2_normalize;
pub mod leaky_relu;
pub mod linear;
pub mod loss;
pub mod multi_similarity;
pub mod optim;
pub mod patch_norm;
pub mod pool;
pub mod simd;
pub mod upsample;
