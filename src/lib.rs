//! loopgan: place recognition across seasons with coupled GANs, on hand-written
//! WGSL compute kernels verified against a rayon CPU reference.
//!
//! Layers: [`shape`] (parameters and shape arithmetic), [`cpu`] (the reference),
//! [`gpu`] (wgpu context and kernel launchers), [`tensor`] and [`ops`] (the
//! dispatch layer), [`audit`] (kernel verification against the reference and
//! against golden files from other frameworks), [`data`] (folders of frames) and
//! [`place`] (distances, sequences, SeqSLAM, metrics, reports); [`mod@bench`] times
//! the kernels, a training step and inference at the model's shapes; [`output`] is how
//! every command's outputs are checked, held and written.

pub mod audit;
pub mod backend;
pub mod bench;
pub mod cpu;
pub mod data;
pub mod error;
pub mod experiment;
pub mod gpu;
pub mod infer;
pub mod nn;
pub mod ops;
pub mod output;
pub mod place;
pub mod plot;
pub mod profile;
pub mod shape;
pub mod tape;
pub mod tensor;
pub mod train;

pub use backend::Backend;
pub use error::{Error, Result};
pub use tensor::Tensor;
