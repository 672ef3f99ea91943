//! Wall-clock timing that waits for the device: the median of `reps` runs after
//! one warm-up run. On the GPU backend every run ends with
//! [`GpuContext::sync`](crate::gpu::GpuContext::sync) before the clock stops, so
//! recorded but unfinished work is never counted as done.

use crate::error::Result;
use crate::gpu;
use crate::tensor::Backend;
use std::time::Instant;

/// Waits until `backend` has finished everything submitted or recorded so far.
pub fn sync(backend: Backend) -> Result<()> {
    match backend {
        Backend::Cpu => Ok(()),
        Backend::Gpu => gpu::context()?.sync(),
    }
}

/// The median of a list of seconds (the upper middle one for an even count).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of `reps` (at least 1) runs of `f` on `backend` after one warm-up run.
pub fn median_seconds(backend: Backend, reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    sync(backend)?;
    let mut v = Vec::with_capacity(reps.max(1));
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        f()?;
        sync(backend)?;
        v.push(t.elapsed().as_secs_f64());
    }
    Ok(median(v))
}
