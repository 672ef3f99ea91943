//! The process's resident memory from `/proc/self/status` (Linux; `None` elsewhere)
//! and the GPU buffer pool's size.

use crate::gpu;
use crate::tensor::Backend;

/// A `/proc/self/status` field in bytes (the file gives kB).
fn status_field(name: &str) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = text.lines().find(|l| l.starts_with(name) && l[name.len()..].starts_with(':'))?;
    let kb: u64 = line[name.len() + 1..].trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// Resident memory now (`VmRSS`), in bytes.
pub fn rss_bytes() -> Option<u64> {
    status_field("VmRSS")
}

/// The peak resident memory (`VmHWM`) since the process started or since
/// [`reset_peak`], in bytes.
pub fn peak_rss_bytes() -> Option<u64> {
    status_field("VmHWM")
}

/// Resets `VmHWM` to the current resident size (writing 5 to `/proc/self/clear_refs`,
/// Linux ≥ 4.0); false when the system does not allow it.
pub fn reset_peak() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

/// Bytes of the GPU buffer pool (every buffer created and not freed: the pool keeps
/// dropped buffers for reuse), now and at its peak; `None` on the CPU backend.
pub fn gpu_pool(backend: Backend) -> Option<(u64, u64)> {
    match backend {
        Backend::Cpu => None,
        Backend::Gpu => gpu::context().ok().map(|c| c.memory()),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_its_own_status_on_linux() {
        if cfg!(target_os = "linux") {
            let (rss, peak) = (super::rss_bytes().unwrap(), super::peak_rss_bytes().unwrap());
            assert!(rss > 0 && peak >= rss, "rss {rss}, peak {peak}");
        }
    }
}
