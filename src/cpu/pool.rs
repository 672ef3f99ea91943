//! Float buffers kept for reuse: the CPU backend's outputs and scratch matrices.
//!
//! A training step allocates the same few hundred buffers every step (activations,
//! gradients, im2col matrices) and frees them when the tape is dropped. Through the
//! allocator each one comes back zero-filled (`calloc` clears a recycled block on the
//! calling thread, before the op's threads start), though every op writes its output in
//! full: at the paper's size a batch-norm forward spent a third of its time clearing its
//! output. Here a freed CPU tensor's buffer (see `Tensor`'s `Drop`) waits for the next
//! request of about its size, which gets it with its old contents.
//!
//! So [`take`] is only for a buffer its user overwrites in full before reading; an
//! accumulator that needs zeros uses `vec![0.0; n]`. The old contents are floats that an
//! earlier tensor held, never read, so results do not depend on them: with
//! [`set_poison`] every taken buffer is filled with NaN first, and the reference tests run
//! that way, so an op that read before writing would fail them.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// Buffers smaller than this (in floats, 64 KiB) go straight to the allocator, which
/// serves small blocks well; only large ones are worth keeping.
const MIN_FLOATS: usize = 16 << 10;
/// A request takes a kept buffer at most this many times its size, so a small tensor does
/// not pin a large block.
const MAX_SLACK: usize = 2;
/// At most this many floats (256 MiB) wait in the pool; a buffer freed beyond that goes
/// back to the allocator. (A paper-size step with 1 GiB allowed ran no faster, and its peak
/// resident memory grew by 400 MiB instead of 80.)
const MAX_KEPT_FLOATS: usize = 64 << 20;

struct Kept {
    /// Buffers by capacity.
    by_capacity: BTreeMap<usize, Vec<Vec<f32>>>,
    /// Their capacities, summed.
    floats: usize,
}

static POOL: Mutex<Kept> = Mutex::new(Kept { by_capacity: BTreeMap::new(), floats: 0 });
static POISON: AtomicBool = AtomicBool::new(false);

/// `len` floats of unspecified contents (an earlier buffer's values, or zeros), for a user
/// that writes every one of them before reading any.
pub fn take(len: usize) -> Vec<f32> {
    let kept = if len < MIN_FLOATS {
        None
    } else {
        POOL.lock().ok().and_then(|mut pool| {
            let cap = *pool.by_capacity.range(len..=len.saturating_mul(MAX_SLACK)).next()?.0;
            let list = pool.by_capacity.get_mut(&cap)?;
            let v = list.pop()?;
            if list.is_empty() {
                pool.by_capacity.remove(&cap);
            }
            pool.floats -= cap;
            Some(v)
        })
    };
    let Some(mut v) = kept else { return vec![if poisoned() { f32::NAN } else { 0.0 }; len] };
    // within capacity: shortening keeps the block, lengthening writes no more than the
    // new tail (the block was at least `len` long)
    v.resize(len, 0.0);
    if poisoned() {
        v.fill(f32::NAN);
    }
    v
}

/// Gives `v`'s block back for a later [`take`] (or to the allocator when it is small or the
/// pool is full).
pub fn recycle(v: Vec<f32>) {
    let cap = v.capacity();
    if cap < MIN_FLOATS {
        return;
    }
    if let Ok(mut pool) = POOL.lock() {
        if pool.floats + cap <= MAX_KEPT_FLOATS {
            pool.floats += cap;
            pool.by_capacity.entry(cap).or_default().push(v);
        }
    }
}

/// Makes every later [`take`] fill its buffer with NaN (for tests: an op that reads an
/// output before writing it then gives NaN instead of a stale value that might pass).
pub fn set_poison(on: bool) {
    POISON.store(on, Ordering::Relaxed);
}

fn poisoned() -> bool {
    POISON.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recycled block comes back to a request of its size or a little smaller, not to a
    /// much smaller one, and poisoned takes are NaN whatever they held.
    #[test]
    fn a_recycled_buffer_serves_the_next_request_of_its_size() {
        let n = MIN_FLOATS * 3 + 5;
        let mut v = take(n);
        v.fill(7.0);
        let p = v.as_ptr();
        recycle(v);
        let small = take(n / 3);
        assert_ne!(small.as_ptr(), p, "a request a third the size took the block");
        let w = take(n - 4);
        assert_eq!((w.as_ptr(), w.len()), (p, n - 4), "the request of about its size did not get the block");
        assert!(w.iter().all(|&x| x == 7.0));
        recycle(w);
        set_poison(true);
        let z = take(n);
        set_poison(false);
        assert!(z.iter().all(|x| x.is_nan()), "a poisoned take kept old values");
        recycle(small);
    }
}
