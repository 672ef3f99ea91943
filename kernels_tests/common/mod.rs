//! Shared test helpers: GPU availability (loud skip, or failure under
//! `LOOPGAN_REQUIRE_GPU=1`) and assertions that report the worst element.

#![allow(dead_code)]

use loopgan::audit::{self, cases::OpCase, Row};
use loopgan::Backend;

/// Whether the GPU backend can run. Without an adapter this prints a loud skip,
/// or panics when `LOOPGAN_REQUIRE_GPU=1` (CI sets it).
pub fn gpu_available() -> bool {
    match loopgan::gpu::context() {
        Ok(_) => true,
        Err(e) => {
            if std::env::var("LOOPGAN_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("LOOPGAN_REQUIRE_GPU=1 but the GPU backend is unavailable: {e}");
            }
            eprintln!("\n*** SKIPPED: no GPU adapter ({e}); set LOOPGAN_REQUIRE_GPU=1 to make this a failure ***\n");
            false
        }
    }
}

/// Panics listing every failed row (with its worst element) if any failed.
pub fn assert_rows(rows: &[Row]) {
    assert!(!rows.is_empty(), "no rows were checked");
    let failed: Vec<String> = rows
        .iter()
        .filter(|r| !r.pass())
        .map(|r| match (&r.cmp, &r.error) {
            (Some(c), _) => format!("{} [{}] {} on {} vs {}: {c}", r.case, r.shape, r.tensor, r.backend, r.reference),
            (None, e) => format!("{} [{}] on {}: error {}", r.case, r.shape, r.backend, e.as_deref().unwrap_or("?")),
        })
        .collect();
    assert!(failed.is_empty(), "{} of {} checks failed:\n{}", failed.len(), rows.len(), failed.join("\n"));
}

/// Runs `cases` on `backend` against its reference (GPU vs CPU, CPU vs direct f64).
pub fn check_cases(cases: &[(String, OpCase)], backend: Backend) -> Vec<Row> {
    cases
        .iter()
        .enumerate()
        .flat_map(|(i, (name, case))| audit::check_case(name, case, 7 + i as u64, backend))
        .collect()
}

/// The model-shape and awkward cases of one op (`conv2d`, `conv_transpose2d`, …) at `batch`.
pub fn cases_of(op: &str, batch: usize) -> Vec<(String, OpCase)> {
    audit::kernel_cases(batch).into_iter().filter(|(_, c)| c.op_name() == op).collect()
}

/// Runs the `loopgan` binary with `args` and waits for it.
pub fn loopgan(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_loopgan")).args(args).output().unwrap()
}

/// A finished command's stdout and stderr together, for assertion messages.
pub fn text(o: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}
