//! The library's typed errors. Every message names what was wrong and, where
//! there is one, what to do about it.

use thiserror::Error;

/// Everything the engine can refuse or fail at.
#[derive(Clone, Debug, Error)]
pub enum Error {
    /// Tensor shapes that do not fit the op.
    #[error("{op}: {msg}")]
    Shape { op: &'static str, msg: String },

    /// A parameter the op does not implement (e.g. dilation, groups).
    #[error("{op}: {what} is not supported ({hint})")]
    Unsupported { op: &'static str, what: String, hint: &'static str },

    /// Tensors of one op live on different backends.
    #[error("{op}: tensors live on different backends ({detail}); move them to one backend first")]
    BackendMismatch { op: &'static str, detail: String },

    /// No usable wgpu adapter.
    #[error(
        "no GPU adapter found{detail}. Install a Vulkan driver (on Debian/Ubuntu: \
         `apt-get install mesa-vulkan-drivers` gives the CPU driver lavapipe), \
         or run with `--backend cpu`"
    )]
    NoAdapter { detail: String },

    /// An error reported by wgpu (device request, validation, mapping).
    #[error("GPU error: {0}")]
    Gpu(String),

    /// File-level problems (golden cases, checkpoints), always naming the file.
    #[error("{path}: {msg}")]
    File { path: String, msg: String },

    /// Training produced a non-finite loss.
    #[error(
        "training diverged at step {step}: loss `{term}` is {value}; the last checkpoint was kept \
         (try a lower --lr, or resume from the checkpoint)"
    )]
    Diverged { step: u64, term: &'static str, value: f32 },

    /// Bad user input that is not about shapes (CLI values, configs).
    #[error("{0}")]
    Invalid(String),
}

/// Shorthand for the library's results.
pub type Result<T> = std::result::Result<T, Error>;

/// A shape error for `op`.
pub(crate) fn shape_err<T>(op: &'static str, msg: impl Into<String>) -> Result<T> {
    Err(Error::Shape { op, msg: msg.into() })
}
