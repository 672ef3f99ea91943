//! Where a tensor's values live and its ops run: a leaf below every layer that
//! names a backend (the profile's scopes, the kernels' dispatch, the tensors).

/// Where a tensor's values live.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Backend {
    /// Host memory; ops run on the rayon reference.
    Cpu,
    /// A wgpu buffer; ops run as WGSL kernels.
    Gpu,
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        })
    }
}
