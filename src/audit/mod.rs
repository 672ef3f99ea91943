//! `loopgan audit`: every kernel checked against a reference, forward and backward.
//!
//! Without golden files, each case runs forward and backward on the tested
//! backend and on its reference: the GPU against the CPU backend, the CPU
//! backend against the direct f64 loops. With `--golden DIR`, each case file
//! made by another framework is run on each chosen backend against its
//! expected tensors.

pub mod cases;
pub mod compare;
pub mod contrastive;
pub mod eval;
pub mod golden;
pub mod image;

use crate::tensor::Backend;
use crate::Result;
pub use compare::{compare, Comparison, Tol};
use serde_json::json;

/// Tolerance for the kernel table: the same as for golden cases ([`golden::tolerance`]).
pub fn kernel_tolerance(op: &cases::OpCase, tensor: &str) -> Tol {
    golden::tolerance(op, tensor)
}

/// One tensor of one case on one backend.
#[derive(Clone, Debug)]
pub struct Row {
    /// Case name (golden: the file name without `.safetensors`).
    pub case: String,
    pub op: &'static str,
    /// Shapes and parameters, for the table.
    pub shape: String,
    /// `y`, `grad_x`, … or `error` when the op refused to run.
    pub tensor: &'static str,
    /// The backend under test.
    pub backend: Backend,
    /// What it was compared with: `cpu`, `direct-f64` or `golden`.
    pub reference: &'static str,
    pub tol: Tol,
    pub cmp: Option<Comparison>,
    /// The error message when the op failed.
    pub error: Option<String>,
}

impl Row {
    pub fn pass(&self) -> bool {
        self.cmp.as_ref().is_some_and(|c| c.pass)
    }
}

fn error_row(
    case: &str,
    op: &'static str,
    shape: String,
    backend: Backend,
    reference: &'static str,
    e: crate::Error,
) -> Row {
    Row {
        case: case.into(),
        op,
        shape,
        tensor: "error",
        backend,
        reference,
        tol: Tol::new(0.0, 0.0),
        cmp: None,
        error: Some(e.to_string()),
    }
}

/// Runs one generated case on `backend` against its reference.
pub fn check_case(name: &str, case: &cases::OpCase, seed: u64, backend: Backend) -> Vec<Row> {
    check_case_with(name, case, seed, backend, eval::on_backend)
}

/// [`check_case`] with `tested` run in place of the backend under test (the reference is
/// run as in [`check_case`]), so a stand-in for a backend can be audited the same way.
pub fn check_case_with(
    name: &str,
    case: &cases::OpCase,
    seed: u64,
    backend: Backend,
    tested: impl Fn(&cases::OpCase, &cases::Inputs, Backend) -> Result<cases::Outputs<f32>>,
) -> Vec<Row> {
    let reference = if backend == Backend::Gpu { "cpu" } else { "direct-f64" };
    let run = || -> Result<Vec<Row>> {
        let inputs = cases::make_inputs(case, seed)?;
        let got = tested(case, &inputs, backend)?;
        let want: cases::Outputs<f64> = match backend {
            Backend::Gpu => eval::on_backend(case, &inputs, Backend::Cpu)?
                .into_iter()
                .map(|(n, v)| (n, compare::widen(&v)))
                .collect(),
            Backend::Cpu => eval::direct(case, &inputs)?,
        };
        Ok(compare_outputs(name, case, backend, reference, &got, &want))
    };
    run().unwrap_or_else(|e| vec![error_row(name, case.op_name(), case.describe(), backend, reference, e)])
}

/// One row per tensor of `got` (what `backend` gave) and `want` (what `reference` gave),
/// paired by name: the reference's tensors in its order, then any `got` has that `want`
/// lacks. A tensor only one side gives, or one side gives twice, is a failing row naming
/// it, so no output goes unchecked without a row saying so.
pub fn compare_outputs(
    name: &str,
    case: &cases::OpCase,
    backend: Backend,
    reference: &'static str,
    got: &cases::Outputs<f32>,
    want: &cases::Outputs<f64>,
) -> Vec<Row> {
    let tol = |tensor: &str| kernel_tolerance(case, tensor);
    let row = |tensor: &'static str, cmp: Comparison| Row {
        case: name.into(),
        op: case.op_name(),
        shape: case.describe(),
        tensor,
        backend,
        reference,
        tol: tol(tensor),
        cmp: Some(cmp),
        error: None,
    };
    let got_names: Vec<&'static str> = got.iter().map(|(n, _)| *n).collect();
    let want_names: Vec<&'static str> = want.iter().map(|(n, _)| *n).collect();
    let mut rows = Vec::new();
    for (i, &(tensor, ref w)) in want.iter().enumerate() {
        if want_names[..i].contains(&tensor) {
            continue;
        }
        let in_want = want_names.iter().filter(|&&n| n == tensor).count();
        let given: Vec<&Vec<f32>> = got.iter().filter(|(n, _)| *n == tensor).map(|(_, v)| v).collect();
        let cmp = match (in_want, given.as_slice()) {
            // the same rule as for golden cases; both sides come from one case, so their
            // shapes agree when their lengths do
            (1, [g]) => compare::compare_tensors(tensor, &[g.len()], &compare::widen(g), &[w.len()], w, tol(tensor)),
            (1, []) => Comparison::refused(
                format!(
                    "`{tensor}`: the reference ({reference}) gives it, but the {backend} backend gives no such tensor"
                ),
                tol(tensor),
            ),
            (1, more) => Comparison::refused(
                format!(
                    "`{tensor}`: the {backend} backend gives it {} times; each output must be given once",
                    more.len()
                ),
                tol(tensor),
            ),
            (n, _) => Comparison::refused(
                format!("`{tensor}`: the reference ({reference}) gives it {n} times; each output must be given once"),
                tol(tensor),
            ),
        };
        rows.push(row(tensor, cmp));
    }
    for (i, &tensor) in got_names.iter().enumerate() {
        if !want_names.contains(&tensor) && !got_names[..i].contains(&tensor) {
            let why = format!(
                "`{tensor}`: the {backend} backend gives it, but the reference ({reference}) has no such tensor to \
                 compare it with"
            );
            rows.push(row(tensor, Comparison::refused(why, tol(tensor))));
        }
    }
    rows
}

/// The kernel table's cases: the model's layers at batch `batch`, then the awkward shapes,
/// the image ops' and the contrastive ops' (at a descriptor head's batch of 32 and awkward shapes).
pub fn kernel_cases(batch: usize) -> Vec<(String, cases::OpCase)> {
    let mut v = cases::model_cases(batch);
    v.extend(cases::awkward_cases());
    v.extend(image::cases(batch).into_iter().map(|(name, c)| (name, cases::OpCase::Image(c))));
    v.extend(contrastive::cases());
    v
}

/// Runs one golden case on `backend` against its expected tensors.
pub fn check_golden(case: &golden::GoldenCase, backend: Backend) -> Vec<Row> {
    let shape = case.op.describe();
    match eval::on_backend(&case.op, &case.inputs, backend) {
        Err(e) => vec![error_row(&case.name, case.op.op_name(), shape, backend, "golden", e)],
        Ok(got) => case
            .expected
            .iter()
            .map(|(tensor, want)| {
                let tol = golden::tolerance(&case.op, tensor);
                let want_shape = case.expected_shapes.get(tensor).cloned().unwrap_or_else(|| vec![want.len()]);
                let cmp = match (got.iter().find(|(n, _)| n == tensor), golden::output_shape(&case.op, tensor)) {
                    (Some((_, g)), Some(got_shape)) => compare::compare_tensors(
                        tensor,
                        &got_shape,
                        &compare::widen(g),
                        &want_shape,
                        &compare::widen(want),
                        tol,
                    ),
                    _ => Comparison::refused(
                        format!("`{tensor}` expected, but {} gives no such tensor", case.op.op_name()),
                        tol,
                    ),
                };
                Row {
                    case: case.name.clone(),
                    op: case.op.op_name(),
                    shape: shape.clone(),
                    tensor,
                    backend,
                    reference: "golden",
                    tol,
                    cmp: Some(cmp),
                    error: None,
                }
            })
            .collect(),
    }
}

/// Every generated case (unless `golden_only`) and every golden case in `golden` on each of
/// `backends`, in that order; the caller fills in the adapter. The cases' seeds are fixed, so
/// a run is repeatable.
pub fn run(backends: &[Backend], batch: usize, golden: Option<&std::path::Path>, golden_only: bool) -> Result<Report> {
    if golden_only && golden.is_none() {
        return Err(crate::Error::Invalid("--golden-only needs --golden DIR".into()));
    }
    if batch == 0 {
        return Err(crate::Error::Invalid("--batch must be at least 1".into()));
    }
    let mut report = Report::default();
    let cases = if golden_only { Vec::new() } else { kernel_cases(batch) };
    for &b in backends {
        for (i, (name, case)) in cases.iter().enumerate() {
            report.kernels.extend(check_case(name, case, 1000 + i as u64, b));
        }
    }
    if let Some(dir) = golden {
        let loaded = golden::list(dir)?.iter().map(|p| golden::load(p)).collect::<Result<Vec<_>>>()?;
        for &b in backends {
            for case in &loaded {
                report.golden.extend(check_golden(case, b));
            }
        }
    }
    Ok(report)
}

/// Everything one `loopgan audit` run checked.
#[derive(Default)]
pub struct Report {
    /// The GPU adapter, when the GPU was audited.
    pub adapter: Option<String>,
    pub kernels: Vec<Row>,
    pub golden: Vec<Row>,
}

impl Report {
    /// Whether every row passed (and something was checked).
    pub fn pass(&self) -> bool {
        let all = self.kernels.iter().chain(&self.golden);
        all.clone().count() > 0 && all.into_iter().all(Row::pass)
    }

    /// The table as text, one line per row.
    pub fn table(&self) -> String {
        let mut s = String::new();
        for (title, rows) in [("kernels", &self.kernels), ("golden cases", &self.golden)] {
            if rows.is_empty() {
                continue;
            }
            s += &format!(
                "{title}\n{:<28} {:<21} {:<16} {:<3} {:<10} {:>10} {:>10} {:>10}  result\n",
                "case", "op", "tensor", "on", "vs", "max|err|", "bound", "max|ref|"
            );
            for r in rows {
                match (&r.cmp, &r.error) {
                    (Some(c), _) => {
                        s += &format!(
                            "{:<28} {:<21} {:<16} {:<3} {:<10} {:>10.3e} {:>10.3e} {:>10.3e}  {}\n",
                            r.case,
                            r.op,
                            r.tensor,
                            r.backend,
                            r.reference,
                            c.max_abs_err,
                            c.bound,
                            c.max_abs_expected,
                            if c.pass { "ok".to_string() } else { format!("FAIL {}", c) }
                        );
                    }
                    (None, e) => {
                        s += &format!(
                            "{:<28} {:<21} {:<16} {:<3} {:<10} FAIL {}\n",
                            r.case,
                            r.op,
                            r.tensor,
                            r.backend,
                            r.reference,
                            e.as_deref().unwrap_or("")
                        );
                    }
                }
            }
            s += "\n";
        }
        let (n, f) =
            self.kernels.iter().chain(&self.golden).fold((0, 0), |(n, f), r| (n + 1, f + (!r.pass()) as usize));
        s +=
            &format!("{} of {n} checks passed{}\n", n - f, if f > 0 { format!(", {f} FAILED") } else { String::new() });
        s
    }

    /// The documented JSON (see README: "Audit JSON").
    pub fn to_json(&self) -> serde_json::Value {
        let row = |r: &Row, golden: bool| {
            let c = r.cmp.as_ref();
            let mut v = json!({
                "case": r.case, "op": r.op, "backend": r.backend.to_string(), "tensor": r.tensor,
                "max_abs_err": c.map(|c| c.max_abs_err).filter(|e| e.is_finite()),
                "max_abs_expected": c.map(|c| c.max_abs_expected),
                "pass": r.pass(),
            });
            if !golden {
                v["shape"] = json!(r.shape);
                v["reference"] = json!(r.reference);
                v["atol"] = json!(r.tol.atol);
                v["rtol"] = json!(r.tol.rtol);
            }
            if let Some(e) = &r.error {
                v["error"] = json!(e);
            }
            if let Some(why) = c.and_then(|c| c.reason.as_ref()) {
                v["reason"] = json!(why);
            }
            v
        };
        json!({
            "adapter": self.adapter,
            "kernels": self.kernels.iter().map(|r| row(r, false)).collect::<Vec<_>>(),
            "golden": self.golden.iter().map(|r| row(r, true)).collect::<Vec<_>>(),
            "pass": self.pass(),
        })
    }
}
