//! Comparing a result against a reference with a stated tolerance.

/// Tolerance on the largest absolute error: a result passes when
/// `max |got − ref| ≤ atol + rtol·max |ref|`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Tol {
    pub atol: f64,
    pub rtol: f64,
}

impl Tol {
    pub const fn new(atol: f64, rtol: f64) -> Self {
        Tol { atol, rtol }
    }
}

/// The outcome of one comparison, with the worst element for diagnosis.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Comparison {
    pub max_abs_err: f64,
    pub max_abs_expected: f64,
    /// The bound the error had to stay within: `atol + rtol·max_abs_expected`.
    pub bound: f64,
    /// Flat index of the worst element, its value and the reference there.
    pub worst_index: usize,
    pub worst_got: f64,
    pub worst_expected: f64,
    pub pass: bool,
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "max |err| {:.3e} (bound {:.3e}, max |ref| {:.3e}); worst at [{}]: got {:.6e}, expected {:.6e}",
            self.max_abs_err, self.bound, self.max_abs_expected, self.worst_index, self.worst_got, self.worst_expected
        )
    }
}

/// Compares `got` with `expected` element by element. A length mismatch or a
/// non-finite value fails with an infinite error.
pub fn compare(got: &[f64], expected: &[f64], tol: Tol) -> Comparison {
    let max_abs_expected = expected.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let bound = tol.atol + tol.rtol * max_abs_expected;
    let mut c = Comparison {
        max_abs_err: 0.0,
        max_abs_expected,
        bound,
        worst_index: 0,
        worst_got: got.first().copied().unwrap_or(f64::NAN),
        worst_expected: expected.first().copied().unwrap_or(f64::NAN),
        pass: true,
    };
    if got.len() != expected.len() {
        c.max_abs_err = f64::INFINITY;
        c.pass = false;
        return c;
    }
    for (i, (&g, &e)) in got.iter().zip(expected).enumerate() {
        let err = if g.is_finite() && e.is_finite() {
            (g - e).abs()
        } else if g == e {
            0.0
        } else {
            f64::INFINITY
        };
        if err > c.max_abs_err || (i == 0 && err == 0.0) {
            c.max_abs_err = err;
            c.worst_index = i;
            c.worst_got = g;
            c.worst_expected = e;
        }
    }
    c.pass = c.max_abs_err <= bound;
    c
}

/// Widens f32 values for [`compare`].
pub fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}
