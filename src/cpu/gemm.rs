//! A safe row-major sgemm over the `gemm` crate family (gemm-common's blocked driver with
//! gemm-f32's microkernels), with the instruction-set path chosen at run time.
//!
//! One binary is right on every x86-64 machine: AVX-512F microkernels (16 lanes, 4×16·6
//! register tile) where the CPU has them, AVX2 + FMA ones where it has those, scalar
//! otherwise. The driver is called with the chosen path's microkernels directly (what the
//! crate's own dispatch does), so a path can also be forced: `LOOPGAN_SGEMM_ISA` =
//! `avx512`, `avx2` or `scalar` (checked by [`isa_from_env`]), and [`sgemm_isa`] runs one
//! path explicitly (the tests run every available one against the f64 loops).
//!
//! Every path sums each output's k terms in a fixed order that depends on the shapes and
//! the path, not on the thread count, so results do not depend on the thread count.

use crate::error::{Error, Result};
use gemm_common::Parallelism;
use std::sync::{Once, OnceLock};

/// One operand: a row-major `[rows, cols]` slice, or its transpose when `t` is set
/// (then the slice is stored `[cols, rows]`).
#[derive(Clone, Copy)]
pub struct Mat<'a> {
    pub data: &'a [f32],
    pub t: bool,
}

impl<'a> Mat<'a> {
    /// A row-major matrix.
    pub fn n(data: &'a [f32]) -> Self {
        Mat { data, t: false }
    }
    /// The transpose of a row-major matrix.
    pub fn t(data: &'a [f32]) -> Self {
        Mat { data, t: true }
    }
    /// (row stride, column stride) of the logical `rows × cols` matrix.
    fn strides(&self, rows: usize, cols: usize) -> (isize, isize) {
        if self.t {
            (1, rows as isize)
        } else {
            (cols as isize, 1)
        }
    }
}

/// An instruction-set path of the sgemm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Isa {
    /// Plain scalar microkernels (any CPU; off x86-64, the gemm crate's own dispatch).
    Scalar,
    /// AVX2 + FMA: 8 lanes (x86-64-v3).
    Avx2,
    /// AVX-512F: 16 lanes (x86-64-v4).
    Avx512,
}

impl Isa {
    /// Every path, slowest first.
    pub const ALL: [Isa; 3] = [Isa::Scalar, Isa::Avx2, Isa::Avx512];

    /// `scalar`, `avx2` or `avx512`: the names `LOOPGAN_SGEMM_ISA` takes and reports show.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// The instructions the path uses, for reports (`AVX-512F`, `AVX2+FMA`, `scalar`).
    pub fn describe(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "AVX2+FMA",
            Isa::Avx512 => "AVX-512F",
        }
    }

    /// Whether this CPU can run the path.
    pub fn is_available(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => Isa::Avx2.is_available() && std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The paths this CPU can run, slowest first.
    pub fn available() -> Vec<Isa> {
        Isa::ALL.into_iter().filter(|i| i.is_available()).collect()
    }

    /// The fastest path this CPU can run.
    pub fn best() -> Isa {
        *Isa::available().last().expect("scalar is always available")
    }

    /// The path called `name` (see [`Isa::name`]).
    pub fn from_name(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name.trim().to_ascii_lowercase())
    }
}

/// The path named by `LOOPGAN_SGEMM_ISA`, if set: an error names an unknown value or a
/// path this CPU cannot run. The CLI checks it at start-up so a typo is not silently ignored.
pub fn isa_from_env() -> Result<Option<Isa>> {
    let Ok(v) = std::env::var("LOOPGAN_SGEMM_ISA") else { return Ok(None) };
    if v.trim().is_empty() {
        return Ok(None);
    }
    let names = || Isa::available().iter().map(|i| i.name()).collect::<Vec<_>>().join(", ");
    match Isa::from_name(&v) {
        Some(i) if i.is_available() => Ok(Some(i)),
        Some(i) => Err(Error::Invalid(format!(
            "LOOPGAN_SGEMM_ISA={v}: this CPU cannot run the {} path; use one of: {}, or unset it",
            i.describe(),
            names()
        ))),
        None => {
            Err(Error::Invalid(format!("LOOPGAN_SGEMM_ISA={v} is not a path; use one of: {}, or unset it", names())))
        }
    }
}

/// The path every [`sgemm`] call takes: `LOOPGAN_SGEMM_ISA` when it names an available
/// path, else [`Isa::best`]. Chosen once per process.
pub fn active_isa() -> Isa {
    static ISA: OnceLock<Isa> = OnceLock::new();
    *ISA.get_or_init(|| isa_from_env().ok().flatten().unwrap_or_else(Isa::best))
}

/// `c[m, n] (+)= a[m, k] · b[k, n]` with `(m, n, k) = dims`, row-major; `accumulate`
/// adds into `c`. `threads` > 1 lets the driver use that many rayon threads. While
/// [`crate::profile::record`] runs, each call's thread time and FLOPs are counted
/// ([`crate::profile::last_gemm_total`], shape by shape in
/// [`crate::profile::last_gemm_shapes`]).
pub fn sgemm(dims: (usize, usize, usize), a: Mat, b: Mat, c: &mut [f32], accumulate: bool, threads: usize) {
    let (m, n, k) = dims;
    let layout = crate::profile::GemmShape::layout_of(a.t, b.t);
    let _g = crate::profile::gemm_scope(crate::profile::GemmShape { m, n, k, layout, threads });
    sgemm_isa(active_isa(), dims, a, b, c, accumulate, threads)
}

/// [`sgemm`] on the path `isa`.
///
/// # Panics
/// If this CPU cannot run `isa` (see [`Isa::is_available`]) or a slice is too short.
pub fn sgemm_isa(
    isa: Isa,
    dims: (usize, usize, usize),
    a: Mat,
    b: Mat,
    c: &mut [f32],
    accumulate: bool,
    threads: usize,
) {
    let (m, n, k) = dims;
    assert!(a.data.len() >= m * k && b.data.len() >= k * n && c.len() >= m * n, "sgemm: slice too short");
    assert!(isa.is_available(), "sgemm: this CPU cannot run the {} path", isa.describe());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    pack_skinny_products();
    let (a_rs, a_cs) = a.strides(m, k);
    let (b_rs, b_cs) = b.strides(k, n);
    let par = if threads > 1 { Parallelism::Rayon(threads) } else { Parallelism::None };
    let args = if column_major_problem(a, b) {
        // cᵀ = bᵀ·aᵀ with cᵀ column-major: the driver's microkernels write column-major
        // tiles and pack the left operand, which they read fastest with unit row stride
        Args {
            m: n,
            n: m,
            k,
            dst: c.as_mut_ptr(),
            dst_cs: n as isize,
            dst_rs: 1,
            read_dst: accumulate,
            lhs: b.data.as_ptr(),
            lhs_cs: b_rs,
            lhs_rs: b_cs,
            rhs: a.data.as_ptr(),
            rhs_cs: a_rs,
            rhs_rs: a_cs,
            par,
        }
    } else {
        Args {
            m,
            n,
            k,
            dst: c.as_mut_ptr(),
            dst_cs: 1,
            dst_rs: n as isize,
            read_dst: accumulate,
            lhs: a.data.as_ptr(),
            lhs_cs: a_cs,
            lhs_rs: a_rs,
            rhs: b.data.as_ptr(),
            rhs_cs: b_cs,
            rhs_rs: b_rs,
            par,
        }
    };
    // SAFETY: the asserts above bound every index the strides can reach
    // ((m-1)·rs + (k-1)·cs < m·k for both layouts), `c` does not alias `a`/`b`, and the
    // path's instructions were checked to exist on this CPU.
    unsafe { args.run(isa) }
}

/// Whether to hand the driver the transposed problem `cᵀ = bᵀ·aᵀ` (a column-major
/// destination, as the `gemm` crate's own entry point does for row-major outputs) rather
/// than `c = a·b` with a row-major destination.
///
/// The orientation depends on the layouts alone (never on the thread count). Measured on
/// the Xeon (AVX-512F; README, "The CPU at the machine's limit"): sgemm 1024³ 195–315
/// GFLOP/s transposed against 106–143 as given (the bench's own, quiet machine), fc1's k = 16
/// weight gradient 1.8 ms against 10 ms for a row-by-row loop; only `a·bᵀ` (fc1's forward, a
/// 16-row product) runs faster as given (1.9–3.0 ms against 6.1–6.2 transposed).
fn column_major_problem(a: Mat, b: Mat) -> bool {
    !b.t || a.t
}

/// Makes the driver pack the left operand of every product wider than one register tile.
///
/// gemm-common reads a left operand stored column by column (unit row stride) in place,
/// unpacked, when the product has at most 8 (one thread) or 16 (several) register tiles of
/// columns (48 / 96 columns: a tile is 6 wide). fc1's input gradient is such a product
/// (`dxᵀ[8192, 16] = Wᵀ·dyᵀ`, W `[512, 8192]`): unpacked, every step down k jumps 32 KiB and
/// every column tile reads W again; packed, W is streamed once into cache-sized panels. On an AMD EPYC
/// (AVX2+FMA path, one thread, side by side in one probe) that call took 8.0–8.4 ms
/// against 13.7–13.8, and 2.4–2.5 against 2.9–3.5 at the Nordland size (batch 32, 2048
/// inputs). Packing only copies, so the microkernels add the same terms in the same order:
/// the same bits either way (the probe compared them).
fn pack_skinny_products() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        gemm_common::gemm::set_lhs_packing_threshold_single_thread(1);
        gemm_common::gemm::set_lhs_packing_threshold_multi_thread(1);
    });
}

/// The driver's raw arguments (column/row strides as gemm-common takes them).
struct Args {
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_cs: isize,
    dst_rs: isize,
    read_dst: bool,
    lhs: *const f32,
    lhs_cs: isize,
    lhs_rs: isize,
    rhs: *const f32,
    rhs_cs: isize,
    rhs_rs: isize,
    par: Parallelism,
}

/// gemm-common's blocked driver with one path's microkernels, as the crate's own
/// dispatch (`gemm_common::gemm_def!`) instantiates it: `dst = 1·dst + 1·lhs·rhs`.
macro_rules! drive {
    ($a:expr, $simd:expr, $lanes:expr, $ukr:path) => {{
        use $ukr as u;
        let a = $a;
        gemm_common::gemm::gemm_basic_generic::<
            _,
            f32,
            { $lanes },
            { u::MR_DIV_N * $lanes },
            { u::NR },
            { u::MR_DIV_N },
            { u::H_M },
            { u::H_N },
        >(
            $simd,
            a.m,
            a.n,
            a.k,
            a.dst,
            a.dst_cs,
            a.dst_rs,
            a.read_dst,
            a.lhs,
            a.lhs_cs,
            a.lhs_rs,
            a.rhs,
            a.rhs_cs,
            a.rhs_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            |x: f32, y: f32, z: f32| x * y + z,
            &u::UKR,
            &u::H_UKR,
            false,
            a.par,
        )
    }};
}

impl Args {
    /// Runs the driver on the problem the fields describe: `dst (+)= lhs · rhs` with `lhs`
    /// `[m, k]`, `rhs` `[k, n]` and `dst` `[m, n]`, element (i, j) of each at
    /// `ptr + i·rs + j·cs` (strides in elements); `read_dst` adds into `dst`.
    ///
    /// # Safety
    /// - `lhs + i·lhs_rs + p·lhs_cs` must be valid for reads for every i < m, p < k, and
    ///   `rhs + p·rhs_rs + j·rhs_cs` for every p < k, j < n (each matrix inside one live
    ///   allocation).
    /// - `dst + i·dst_rs + j·dst_cs` must be valid for writes for every i < m, j < n, and
    ///   for reads of initialised values when `read_dst`; distinct (i, j) must be distinct
    ///   elements, since with `Parallelism::Rayon` several threads write tiles of `dst` at once.
    /// - `dst` must not overlap `lhs` or `rhs`, and nothing else may read or write any of
    ///   them during the call.
    /// - The pointers need f32 alignment only (what slice pointers have): the microkernels
    ///   load and store unaligned.
    /// - The CPU must be able to run `isa` ([`Isa::is_available`]).
    unsafe fn run(self, isa: Isa) {
        use gemm_common::simd::MixedSimd;
        match isa {
            #[cfg(target_arch = "x86_64")]
            Isa::Scalar => {
                drive!(self, gemm_common::simd::Scalar, 1, gemm_f32::microkernel::scalar::f32)
            }
            // off x86-64 the crate's own dispatch picks the target's SIMD (NEON on aarch64)
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Scalar => gemm_f32::gemm::f32::get_gemm_fn()(
                self.m,
                self.n,
                self.k,
                self.dst,
                self.dst_cs,
                self.dst_rs,
                self.read_dst,
                self.lhs,
                self.lhs_cs,
                self.lhs_rs,
                self.rhs,
                self.rhs_cs,
                self.rhs_rs,
                1.0,
                1.0,
                false,
                false,
                false,
                self.par,
            ),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => {
                let simd = <gemm_common::simd::V3 as MixedSimd<f32, f32, f32, f32>>::try_new().expect("AVX2+FMA");
                drive!(self, simd, 8, gemm_f32::microkernel::fma::f32)
            }
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => {
                let simd = <gemm_common::simd::V4 as MixedSimd<f32, f32, f32, f32>>::try_new().expect("AVX-512F");
                drive!(self, simd, 16, gemm_f32::microkernel::avx512f::f32)
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("only the scalar path exists off x86-64"),
        }
    }
}
