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
    /// Why the comparison failed when that is not (only) an error over the bound: the
    /// shapes differ, an expected value is not finite, the result holds NaN or ±inf, or
    /// the bound is not finite.
    pub reason: Option<String>,
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(r) = &self.reason {
            return write!(f, "{r}");
        }
        write!(
            f,
            "max |err| {:.3e} (bound {:.3e}, max |ref| {:.3e}); worst at [{}]: got {:.6e}, expected {:.6e}",
            self.max_abs_err, self.bound, self.max_abs_expected, self.worst_index, self.worst_got, self.worst_expected
        )
    }
}

impl Comparison {
    /// A comparison that could not be made (a tensor missing on one side, given twice, …):
    /// it fails, with `reason` saying why and an infinite error; its bound is `tol`'s for
    /// an empty reference.
    pub fn refused(reason: String, tol: Tol) -> Comparison {
        Comparison {
            max_abs_err: f64::INFINITY,
            max_abs_expected: 0.0,
            bound: tol.atol,
            worst_index: 0,
            worst_got: f64::NAN,
            worst_expected: f64::NAN,
            pass: false,
            reason: Some(reason),
        }
    }
}

/// Compares `got` with `expected` element by element, as [`compare_tensors`] does for two
/// flat tensors of their lengths.
pub fn compare(got: &[f64], expected: &[f64], tol: Tol) -> Comparison {
    compare_tensors("", &[got.len()], got, &[expected.len()], expected, tol)
}

/// Compares tensor `name` as the kernel gives it (`got_shape`, `got`) with its reference
/// (`expected_shape`, `expected`). It passes only when
///
/// - the shapes are equal (not only the element counts) and each holds as many values as
///   its shape says;
/// - every expected value is finite: a NaN or ±inf in a reference is refused, since it
///   would make the bound `atol + rtol·max |expected|` infinite (or the error NaN);
/// - every value the kernel gives is finite;
/// - the bound is finite and `max |got − expected| ≤ bound`.
///
/// Otherwise it fails, with [`Comparison::reason`] naming the tensor (when `name` is not
/// empty), the shapes or the first offending element.
pub fn compare_tensors(
    name: &str,
    got_shape: &[usize],
    got: &[f64],
    expected_shape: &[usize],
    expected: &[f64],
    tol: Tol,
) -> Comparison {
    let label = if name.is_empty() { String::new() } else { format!("`{name}`: ") };
    let max_abs_expected = expected.iter().fold(0.0f64, |m, v| if v.abs() > m || v.is_nan() { v.abs() } else { m });
    let bound = tol.atol + tol.rtol * max_abs_expected;
    let mut c = Comparison {
        max_abs_err: 0.0,
        max_abs_expected,
        bound,
        worst_index: 0,
        worst_got: got.first().copied().unwrap_or(f64::NAN),
        worst_expected: expected.first().copied().unwrap_or(f64::NAN),
        pass: false,
        reason: None,
    };
    let fail = |mut c: Comparison, why: String| {
        c.max_abs_err = f64::INFINITY;
        c.pass = false;
        c.reason = Some(format!("{label}{why}"));
        c
    };
    let numel = |s: &[usize]| s.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    if got_shape != expected_shape {
        return fail(c, format!("shape {expected_shape:?} expected, the kernel gives {got_shape:?}"));
    }
    if numel(expected_shape) != Some(expected.len()) {
        return fail(c, format!("{} expected values for shape {expected_shape:?}", expected.len()));
    }
    if numel(got_shape) != Some(got.len()) {
        return fail(c, format!("the kernel gives {} values for shape {got_shape:?}", got.len()));
    }
    let non_finite = |v: &[f64]| {
        v.iter().position(|x| !x.is_finite()).map(|i| (i, v[i], v.iter().filter(|x| !x.is_finite()).count()))
    };
    if let Some((i, v, n)) = non_finite(expected) {
        c.worst_index = i;
        c.worst_expected = v;
        c.worst_got = got[i];
        return fail(
            c,
            format!(
                "expected value {v} at [{i}] ({n} of {} not finite); golden/expected values must be finite",
                expected.len()
            ),
        );
    }
    for (i, (&g, &e)) in got.iter().zip(expected).enumerate() {
        let err = if g.is_finite() { (g - e).abs() } else { f64::INFINITY };
        if err > c.max_abs_err || i == 0 {
            c.max_abs_err = err;
            c.worst_index = i;
            c.worst_got = g;
            c.worst_expected = e;
        }
    }
    if let Some((i, v, n)) = non_finite(got) {
        c.worst_index = i;
        c.worst_got = v;
        c.worst_expected = expected[i];
        return fail(
            c,
            format!("the kernel gives {v} at [{i}] ({n} of {} not finite), expected {:.6e}", got.len(), expected[i]),
        );
    }
    if !bound.is_finite() {
        let why = format!("the bound atol + rtol·max |expected| = {bound} is not finite, so nothing can pass");
        let err = c.max_abs_err;
        let mut c = fail(c, why);
        c.max_abs_err = err;
        return c;
    }
    c.pass = c.max_abs_err <= bound;
    c
}

/// Widens f32 values for [`compare`].
pub fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: Tol = Tol::new(1e-5, 1e-4);

    #[test]
    fn equal_finite_values_pass_and_an_error_over_the_bound_fails() {
        let c = compare(&[1.0, 2.0, -3.0], &[1.0, 2.0, -3.0], TOL);
        assert!(c.pass && c.reason.is_none() && c.max_abs_err == 0.0);
        let c = compare(&[1.0, 2.01, -3.0], &[1.0, 2.0, -3.0], TOL);
        assert!(!c.pass && c.worst_index == 1 && c.reason.is_none());
        // signed zeros compare as values
        assert!(compare(&[-0.0], &[0.0], Tol::new(0.0, 0.0)).pass);
    }

    #[test]
    fn a_non_finite_expected_value_is_refused_whatever_the_result() {
        for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            let want = [1e6, 2e6, bad, 4e6];
            // the same values, the same non-finite value, or anything else: all fail
            for got in [want, [0.0; 4], [1e6, 2e6, 3e6, 4e6]] {
                let c = compare_tensors("y", &[4], &got, &[4], &want, TOL);
                assert!(!c.pass, "{bad} passed with {got:?}");
                let r = c.reason.unwrap();
                assert!(r.contains("`y`") && r.contains("[2]") && r.contains("finite"), "{r}");
            }
        }
    }

    #[test]
    fn nan_or_inf_in_the_result_fails() {
        for bad in [f64::NAN, f64::INFINITY] {
            let c = compare_tensors("grad_x", &[3], &[1.0, bad, 3.0], &[3], &[1.0, 2.0, 3.0], Tol::new(f64::MAX, 1.0));
            assert!(!c.pass && c.worst_index == 1, "{c}");
            assert!(c.to_string().contains("`grad_x`") && c.to_string().contains("[1]"), "{c}");
        }
    }

    #[test]
    fn a_bound_that_is_not_finite_never_passes() {
        for tol in [Tol::new(f64::INFINITY, 0.0), Tol::new(0.0, f64::INFINITY), Tol::new(f64::NAN, 0.0)] {
            let c = compare(&[1.0], &[1.0], tol);
            assert!(!c.pass && c.reason.as_deref().unwrap().contains("not finite"), "{c}");
        }
        let c = compare(&[1e308], &[1e308], Tol::new(0.0, 10.0));
        assert!(!c.pass, "{c}");
    }

    #[test]
    fn shapes_are_compared_not_only_element_counts() {
        let v = vec![0.5; 160];
        let c = compare_tensors("grad_x", &[2, 5, 4, 4], &v, &[160], &v, TOL);
        assert!(!c.pass);
        assert_eq!(c.to_string(), "`grad_x`: shape [160] expected, the kernel gives [2, 5, 4, 4]");
        let c = compare_tensors("y", &[2, 3], &v[..6], &[2, 4], &v[..8], TOL);
        assert!(!c.pass && c.to_string().contains("[2, 4]") && c.to_string().contains("[2, 3]"), "{c}");
        // values that do not match their own shape
        assert!(!compare_tensors("y", &[2, 2], &v[..4], &[2, 2], &v[..3], TOL).pass);
        assert!(!compare_tensors("y", &[2, 2], &v[..5], &[2, 2], &v[..4], TOL).pass);
        // lengths differ in the flat form
        let c = compare(&v[..3], &v[..4], TOL);
        assert!(!c.pass && c.to_string().contains("shape [4] expected, the kernel gives [3]"), "{c}");
        assert!(compare(&[], &[], TOL).pass);
    }
}
