//! A safe row-major wrapper over the `gemm` crate's sgemm.

use gemm::Parallelism;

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

/// `c[m, n] (+)= a[m, k] · b[k, n]` with `(m, n, k) = dims`, row-major; `accumulate`
/// adds into `c`. `threads` > 1 lets the gemm crate use rayon itself.
pub fn sgemm(dims: (usize, usize, usize), a: Mat, b: Mat, c: &mut [f32], accumulate: bool, threads: usize) {
    let (m, n, k) = dims;
    assert!(a.data.len() >= m * k && b.data.len() >= k * n && c.len() >= m * n, "sgemm: slice too short");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    let (a_rs, a_cs) = a.strides(m, k);
    let (b_rs, b_cs) = b.strides(k, n);
    let par = if threads > 1 { Parallelism::Rayon(threads) } else { Parallelism::None };
    // SAFETY: the asserts above bound every index the strides can reach
    // ((m-1)·rs + (k-1)·cs < m·k for both layouts), and `c` does not alias `a`/`b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a_cs,
            a_rs,
            b.data.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}
