//! Unsupported parameters and shape mismatches are typed errors naming the op
//! and the shapes, never panics.

use loopgan::shape::{BatchNorm2d, Conv2d, ConvTranspose2d, Mode};
use loopgan::{ops, Error, Tensor};

fn t(shape: &[usize]) -> Tensor {
    Tensor::from_vec(shape, vec![0.5; shape.iter().product()]).unwrap()
}

#[test]
fn conv2d_rejects_dilation_groups_and_mismatches() {
    let (x, w) = (t(&[2, 3, 8, 8]), t(&[4, 3, 3, 3]));
    let e = ops::conv2d(&x, &w, None, &Conv2d { dilation: 2, ..Conv2d::new(1, 1) }).unwrap_err();
    assert!(matches!(e, Error::Unsupported { op: "conv2d", .. }) && e.to_string().contains("dilation 2"), "{e}");
    let e = ops::conv2d(&x, &w, None, &Conv2d { groups: 3, ..Conv2d::new(1, 1) }).unwrap_err();
    assert!(e.to_string().contains("groups 3"), "{e}");
    let e = ops::conv2d(&x, &t(&[4, 5, 3, 3]), None, &Conv2d::new(1, 1)).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "conv2d", .. }), "{e}");
    assert!(e.to_string().contains("[2, 3, 8, 8]") && e.to_string().contains("[4, 5, 3, 3]"), "{e}");
    let e = ops::conv2d(&x, &w, Some(&t(&[5])), &Conv2d::new(1, 1)).unwrap_err();
    assert!(e.to_string().contains("bias") && e.to_string().contains("[4]"), "{e}");
    let e = ops::conv2d(&t(&[2, 3, 8]), &w, None, &Conv2d::new(1, 1)).unwrap_err();
    assert!(e.to_string().contains("4-D") && e.to_string().contains("[2, 3, 8]"), "{e}");
    let e = ops::conv2d(&t(&[1, 3, 2, 2]), &t(&[4, 3, 5, 5]), None, &Conv2d::new(1, 0)).unwrap_err();
    assert!(e.to_string().contains("does not fit"), "{e}");
    let e = ops::conv2d(&x, &w, None, &Conv2d::new(0, 1)).unwrap_err();
    assert!(e.to_string().contains("stride 0"), "{e}");
    let e = ops::conv2d_backward(&x, &w, &t(&[2, 4, 7, 8]), false, &Conv2d::new(1, 1)).unwrap_err();
    assert!(e.to_string().contains("conv2d backward") && e.to_string().contains("grad_y"), "{e}");
}

#[test]
fn conv_transpose2d_rejects_bad_parameters() {
    let (x, w) = (t(&[1, 3, 4, 4]), t(&[3, 2, 4, 4]));
    let e = ops::conv_transpose2d(&x, &w, None, &ConvTranspose2d::new(2, 1, 2)).unwrap_err();
    assert!(
        matches!(e, Error::Unsupported { op: "conv_transpose2d", .. }) && e.to_string().contains("output_padding 2"),
        "{e}"
    );
    let e = ops::conv_transpose2d(&x, &w, None, &ConvTranspose2d { groups: 2, ..ConvTranspose2d::new(2, 1, 0) })
        .unwrap_err();
    assert!(e.to_string().contains("groups 2"), "{e}");
    let e = ops::conv_transpose2d(&x, &t(&[2, 3, 4, 4]), None, &ConvTranspose2d::new(2, 1, 0)).unwrap_err();
    assert!(matches!(e, Error::Shape { .. }) && e.to_string().contains("[2, 3, 4, 4]"), "{e}");
    let e =
        ops::conv_transpose2d(&t(&[1, 3, 1, 1]), &t(&[3, 2, 1, 1]), None, &ConvTranspose2d::new(1, 1, 0)).unwrap_err();
    assert!(e.to_string().contains("empty output"), "{e}");
}

#[test]
fn batch_norm2d_and_leaky_relu_reject_mismatches() {
    let x = t(&[2, 3, 4, 4]);
    let (g, b) = (t(&[3]), t(&[3]));
    let (mut rm, mut rv) = (t(&[4]), t(&[3]));
    let e = ops::batch_norm2d(&x, &g, &b, &mut rm, &mut rv, &BatchNorm2d::default(), Mode::Train).unwrap_err();
    assert!(e.to_string().contains("running_mean") && e.to_string().contains("[4]"), "{e}");
    let (mut rm, mut rv) = (t(&[1]), t(&[1]));
    let e = ops::batch_norm2d(
        &t(&[1, 1, 1, 1]),
        &t(&[1]),
        &t(&[1]),
        &mut rm,
        &mut rv,
        &BatchNorm2d::default(),
        Mode::Train,
    )
    .unwrap_err();
    assert!(e.to_string().contains("more than one value per channel"), "{e}");
    let e = ops::leaky_relu_backward(&x, &t(&[2, 3, 4]), 0.2).unwrap_err();
    assert!(matches!(e, Error::Shape { op: "leaky_relu backward", .. }), "{e}");
}
