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

    /// Training produced a non-finite loss, weight, batch-norm running statistic or optimizer
    /// state: the run stops at that step without saving it.
    #[error("training diverged at step {step}: {what} is {value}; {}", diverged_advice(lower, kept.as_deref()))]
    Diverged {
        step: u64,
        /// What held the value: "loss `g_total`", "a value of tensor `adam.d_a.fc1.weight.v`".
        what: String,
        value: f32,
        /// The learning rates to lower, with their values.
        lower: String,
        /// The last good checkpoint, as "PATH (step N)", when the run saved one.
        kept: Option<String>,
    },

    /// Another run (this process's or another's) holds the run folder.
    #[error(
        "{dir} is in use by another run ({}); wait for it to finish, or choose another --out",
        holder(*pid)
    )]
    FolderInUse { dir: String, pid: Option<u32> },

    /// Another process (this one or another) is writing the output file or folder.
    #[error(
        "{path} is being written by another loopgan process ({}); wait for it to finish, or choose another --out",
        holder(*pid)
    )]
    OutputInUse { path: String, pid: Option<u32> },

    /// Bad user input that is not about shapes (CLI values, configs).
    #[error("{0}")]
    Invalid(String),
}

fn diverged_advice(lower: &str, kept: Option<&str>) -> String {
    match kept {
        Some(ck) => format!("{ck} was kept; resume from it with lower {lower}, or start again"),
        None => format!(
            "nothing of the diverged state was saved; start again with lower {lower} \
             (or resume from an earlier checkpoint with them)"
        ),
    }
}

fn holder(pid: Option<u32>) -> String {
    pid.map_or("PID unknown".into(), |p| format!("PID {p}"))
}

/// Shorthand for the library's results.
pub type Result<T> = std::result::Result<T, Error>;

/// A shape error for `op`.
pub(crate) fn shape_err<T>(op: &'static str, msg: impl Into<String>) -> Result<T> {
    Err(Error::Shape { op, msg: msg.into() })
}
