//! The kernel audit pairs a backend's outputs with its reference's by name: a backend
//! stand-in that leaves a tensor out, adds one or gives one twice fails the case with a
//! row naming that tensor, and the test helpers' comparisons refuse NaN, ±inf and
//! lengths that differ.

mod common;

use loopgan::audit::cases::{Inputs, OpCase, Outputs};
use loopgan::audit::{self, eval, Row, Tol};
use loopgan::shape::Conv2d;
use loopgan::Backend;

/// A small conv with a bias: its outputs are y, grad_x, grad_weight and grad_bias.
fn conv_with_bias() -> OpCase {
    OpCase::Conv2d { x: vec![1, 2, 5, 5], weight: vec![3, 2, 3, 3], bias: true, p: Conv2d::new(1, 1) }
}

fn adam() -> OpCase {
    OpCase::Optimizer { len: 7, adam: true, steps: 3 }
}

/// The CPU backend's outputs of `case`, then `edit` applied to them.
fn stand_in(edit: fn(&mut Outputs<f32>)) -> impl Fn(&OpCase, &Inputs, Backend) -> loopgan::Result<Outputs<f32>> {
    move |case: &OpCase, inputs: &Inputs, backend: Backend| {
        let mut out = eval::on_backend(case, inputs, backend)?;
        edit(&mut out);
        Ok(out)
    }
}

fn audit(case: &OpCase, edit: fn(&mut Outputs<f32>)) -> Vec<Row> {
    audit::check_case_with("stand-in", case, 3, Backend::Cpu, stand_in(edit))
}

/// The failing rows, as `tensor: reason`.
fn failures(rows: &[Row]) -> Vec<String> {
    rows.iter()
        .filter(|r| !r.pass())
        .map(|r| format!("{}: {}", r.tensor, r.cmp.as_ref().map(|c| c.to_string()).unwrap_or_default()))
        .collect()
}

#[test]
fn the_unedited_backend_passes_every_tensor_of_the_reference() {
    for (case, names) in [
        (conv_with_bias(), &["y", "grad_x", "grad_weight", "grad_bias"][..]),
        (adam(), &["weight_update", "adam_m", "adam_v"][..]),
    ] {
        let rows = audit(&case, |_| {});
        assert_eq!(rows.iter().map(|r| r.tensor).collect::<Vec<_>>(), names);
        common::assert_rows(&rows);
    }
}

#[test]
fn a_backend_that_drops_grad_bias_fails_naming_it() {
    let rows = audit(&conv_with_bias(), |out| out.retain(|(n, _)| *n != "grad_bias"));
    let f = failures(&rows);
    assert_eq!(f.len(), 1, "{f:?}");
    assert!(f[0].starts_with("grad_bias: ") && f[0].contains("gives no such tensor"), "{f:?}");
    assert!(rows.iter().filter(|r| r.tensor != "grad_bias").all(Row::pass));
}

#[test]
fn a_backend_that_drops_adam_state_fails_naming_it() {
    let rows = audit(&adam(), |out| out.retain(|(n, _)| *n != "adam_v"));
    let f = failures(&rows);
    assert_eq!(f.len(), 1, "{f:?}");
    assert!(f[0].starts_with("adam_v: ") && f[0].contains("the reference (direct-f64) gives it"), "{f:?}");
}

#[test]
fn a_backend_that_adds_a_tensor_fails_naming_it() {
    let rows = audit(&conv_with_bias(), |out| out.push(("grad_y", vec![0.0; 4])));
    let f = failures(&rows);
    assert_eq!(f.len(), 1, "{f:?}");
    assert!(f[0].starts_with("grad_y: ") && f[0].contains("has no such tensor"), "{f:?}");
    assert_eq!(rows.len(), 5);
}

#[test]
fn a_tensor_given_twice_or_out_of_order_is_judged_by_name() {
    // the same tensors in another order: each still meets its own reference
    common::assert_rows(&audit(&conv_with_bias(), |out| out.reverse()));
    // a second grad_x, even an equal one, is refused
    let rows = audit(&conv_with_bias(), |out| {
        let dup = out.iter().find(|(n, _)| *n == "grad_x").unwrap().clone();
        out.push(dup);
    });
    let f = failures(&rows);
    assert_eq!(f.len(), 1, "{f:?}");
    assert!(f[0].starts_with("grad_x: ") && f[0].contains("2 times"), "{f:?}");
}

#[test]
fn the_audit_table_reports_the_missing_tensor() {
    let rows = audit(&conv_with_bias(), |out| out.retain(|(n, _)| *n != "grad_bias"));
    let report = audit::Report { adapter: None, kernels: rows, golden: Vec::new() };
    assert!(!report.pass());
    let table = report.table();
    assert!(table.contains("grad_bias") && table.contains("1 FAILED"), "{table}");
    let json = report.to_json();
    let row = json["kernels"].as_array().unwrap().iter().find(|r| r["tensor"] == "grad_bias").unwrap();
    assert_eq!(row["pass"], false);
    assert!(row["reason"].as_str().unwrap().contains("no such tensor"), "{row}");
}

#[test]
fn the_test_helpers_refuse_non_finite_values_and_length_mismatches() {
    let tol = Tol::new(1e-5, 1e-4);
    let want = [1.0f32, -2.0, 3.0];
    assert!(common::close(&want, &want, tol).pass);
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut got = want;
        got[1] = bad;
        // NaN or ±inf in the result, in the reference, or on both sides
        assert!(!common::close(&got, &want, tol).pass, "{bad} in the result passed");
        assert!(!common::close(&want, &got, tol).pass, "{bad} in the reference passed");
        assert!(!common::close(&got, &got, tol).pass, "{bad} on both sides passed");
    }
    assert!(!common::close(&want[..2], &want, tol).pass, "a shorter result passed");
    assert!(!common::close(&want, &want[..2], tol).pass, "a longer result passed");
    assert!(!common::close(&[], &want, tol).pass, "an empty result passed");
    let r = std::panic::catch_unwind(|| common::assert_close("y", &[1.0, f32::NAN], &[1.0, 2.0], tol));
    let msg = *r.unwrap_err().downcast::<String>().unwrap();
    assert!(msg.contains("y: ") && msg.contains("[1]"), "{msg}");
}
