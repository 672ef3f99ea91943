//! Elementwise kernels compiled for the widest vector path the CPU has.
//!
//! The crate builds for baseline x86-64 (SSE2), so a plain loop over slices runs 4 f32
//! lanes even on an AVX-512 machine. `multiversion!` compiles one function body three
//! times — AVX-512F, AVX2 + FMA, baseline — and calls the copy for the sgemm's path
//! ([`super::gemm::active_isa`], so `LOOPGAN_SGEMM_ISA` forces it too). The body is the
//! same Rust in all three: the compiler never reorders float sums nor fuses a multiply
//! and an add without being told, so every copy gives the same bits; only the width of
//! the registers differs.
//!
//! `Planes` hands out the planes of one channel of `[n, c, plane]` as disjoint mutable
//! slices, so per-channel kernels (batch norm) can write their outputs in parallel.

/// Defines `fn name(args) -> ret { body }` that runs `body` compiled for AVX-512F, for
/// AVX2 + FMA or for the baseline, whichever [`crate::cpu::gemm::active_isa`] names, and
/// `fn name_on(isa, args)` that runs the copy for `isa` (panics if this CPU cannot run it),
/// so tests can hold the copies against each other. The arguments must be plain
/// (non-generic) types; the body may call `#[inline(always)]` helpers, which are compiled
/// into each copy.
///
/// The body becomes a safe `fn`, sound for any arguments; the copies are `unsafe fn v4` /
/// `v3` only because of their `#[target_feature]`, so each one's `# Safety` contract is
/// the CPU features alone (AVX-512F + AVX2 + FMA, AVX2 + FMA), which `name_on` checks
/// before it calls one.
macro_rules! multiversion {
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $on:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            $on($crate::cpu::gemm::active_isa(), $($arg),*)
        }

        /// The copy of the function of the same name without `_on` for `isa`.
        ///
        /// # Panics
        /// If this CPU cannot run `isa`.
        #[allow(clippy::too_many_arguments, dead_code)]
        #[inline(always)]
        $vis fn $on(isa: $crate::cpu::gemm::Isa, $($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            #[allow(clippy::too_many_arguments)]
            fn body($($arg: $ty),*) $(-> $ret)? $body
            /// `body` compiled for AVX-512F (with AVX2 and FMA).
            ///
            /// # Safety
            /// The CPU must have AVX-512F, AVX2 and FMA (`Isa::Avx512.is_available()`).
            /// That is the whole contract: `body` is a safe `fn`, so there are no lengths,
            /// strides or alignment for the caller to vouch for.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn v4($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            /// `body` compiled for AVX2 and FMA.
            ///
            /// # Safety
            /// The CPU must have AVX2 and FMA (`Isa::Avx2.is_available()`); as for `v4`,
            /// that is the whole contract.
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn v3($($arg: $ty),*) $(-> $ret)? { body($($arg),*) }
            assert!(isa.is_available(), "this CPU cannot run the {} path", isa.describe());
            match isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: checked above: this CPU has the path's instructions
                $crate::cpu::gemm::Isa::Avx512 => unsafe { v4($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above
                $crate::cpu::gemm::Isa::Avx2 => unsafe { v3($($arg),*) },
                _ => body($($arg),*),
            }
        }
    };
}
pub(crate) use multiversion;

/// The planes of `buf: [n, c, plane]` grouped by channel: entry `ch` holds the `n` planes
/// `buf[(i·c + ch)·plane ..][..plane]`, i = 0..n in order, as disjoint mutable slices.
pub fn planes_by_channel(buf: &mut [f32], c: usize, plane: usize) -> Vec<Vec<&mut [f32]>> {
    let n = if plane == 0 || c == 0 { 0 } else { buf.len() / (c * plane) };
    let mut by_c: Vec<Vec<&mut [f32]>> = (0..c).map(|_| Vec::with_capacity(n)).collect();
    if plane > 0 && c > 0 {
        for (i, p) in buf.chunks_exact_mut(plane).enumerate() {
            by_c[i % c].push(p);
        }
    }
    by_c
}

/// Lanes of the fixed-order f64 sums ([`Sum8`]).
pub const SUM_LANES: usize = 8;

/// A sum in eight f64 lanes with a fixed order: value `j` of each run of `add_run` goes to
/// lane `j % 8` (the run's last `len % 8` values to a ninth, sequential lane), and
/// [`Sum8::total`] adds the eight lanes left to right, then the ninth. The order depends on
/// the run lengths only — not on the thread count nor the vector width — and the eight
/// lane additions are independent, so they run as one vector add.
#[derive(Clone, Copy, Debug)]
pub struct Sum8 {
    lanes: [f64; SUM_LANES],
    tail: f64,
}

impl Default for Sum8 {
    fn default() -> Self {
        Sum8 { lanes: [0.0; SUM_LANES], tail: 0.0 }
    }
}

impl Sum8 {
    /// Adds `f(j)` for j = 0..len, `f` given eight values at a time by `chunk(j0)` (for
    /// j0 = 0, 8, …) and one at a time by `one(j)` for the last `len % 8`.
    #[inline(always)]
    pub fn add_run(&mut self, len: usize, chunk: impl Fn(usize) -> [f64; SUM_LANES], one: impl Fn(usize) -> f64) {
        let body = len / SUM_LANES * SUM_LANES;
        let mut j = 0;
        while j < body {
            let v = chunk(j);
            for (l, v) in self.lanes.iter_mut().zip(v) {
                *l += v;
            }
            j += SUM_LANES;
        }
        for j in body..len {
            self.tail += one(j);
        }
    }

    /// The eight lanes left to right, then the tail lane.
    #[inline(always)]
    pub fn total(&self) -> f64 {
        self.lanes.iter().fold(0.0, |s, &v| s + v) + self.tail
    }
}

/// What the tests that hold [`multiversion!`] copies against each other share.
#[cfg(test)]
pub(crate) mod testing {
    /// Lengths below, at and past the vector widths (4, 8 and 16 lanes).
    pub const LENGTHS: [usize; 5] = [1, 7, 16, 33, 100];

    /// `len` deterministic values in about [−1.1, 1.1), different for each `seed`.
    pub fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed * 131) % 211) as f32 / 97.0 - 1.1).collect()
    }

    /// The bit patterns of `v`, for exact comparisons (NaN and −0.0 included).
    pub fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|v| v.to_bits()).collect()
    }
}
