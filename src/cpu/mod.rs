//! The CPU reference backend: plain functions over slices, parallel with rayon.
//!
//! These functions define what every op means; the GPU kernels are tested
//! against them, and they are in turn tested against the direct f64 loops of
//! [`direct`].

pub mod batch_norm;
pub mod conv;
pub mod direct;
pub mod gemm;
pub mod leaky_relu;
