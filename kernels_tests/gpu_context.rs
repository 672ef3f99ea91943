//! The GPU context on its own (a test binary of its own, so no concurrent test
//! allocates meanwhile): pipelines are built once, buffers come from the pool,
//! an op given tensors from two backends is an error, and a training step is
//! one submission that allocates nothing once warm.

mod common;

use common::gpu_available;
use loopgan::data::synth::{generate, SynthConfig};
use loopgan::data::Domain;
use loopgan::nn::model::Gan;
use loopgan::shape::Conv2d;
use loopgan::train::{TrainOptions, Trainer};
use loopgan::{ops, Backend, Error, Tensor};

fn step() -> Vec<f32> {
    let x = Tensor::new(&[2, 5, 9, 9], vec![0.5; 810], Backend::Gpu).unwrap();
    let w = Tensor::new(&[3, 5, 3, 3], vec![0.1; 135], Backend::Gpu).unwrap();
    let y = ops::conv2d(&x, &w, None, &Conv2d::new(1, 1)).unwrap();
    let y = ops::leaky_relu(&y, 0.2).unwrap();
    y.to_vec().unwrap()
}

#[test]
fn pipelines_cached_buffers_pooled_backends_not_mixed() {
    if !gpu_available() {
        return;
    }
    let ctx = loopgan::gpu::context().unwrap();
    let first = step();
    // interior output: 5 channels × 3×3 taps of 0.5·0.1
    assert!((first[40] - 2.25).abs() < 1e-5, "interior value {}", first[40]);
    assert!((first[0] - 0.5 * 0.1 * 20.0).abs() < 1e-5, "corner value {}", first[0]);
    let (built, (bytes, _)) = (ctx.pipelines_built(), ctx.memory());
    for _ in 0..5 {
        assert_eq!(step(), first);
    }
    assert_eq!(ctx.pipelines_built(), built, "a pipeline was built again");
    assert_eq!(ctx.memory().0, bytes, "repeating a step allocated new device buffers");

    let x = Tensor::new(&[1, 5, 9, 9], vec![0.5; 405], Backend::Gpu).unwrap();
    let w = Tensor::new(&[3, 5, 3, 3], vec![0.1; 135], Backend::Cpu).unwrap();
    let e = ops::conv2d(&x, &w, None, &Conv2d::new(1, 1)).unwrap_err();
    assert!(matches!(e, Error::BackendMismatch { op: "conv2d", .. }), "{e}");
    assert!(e.to_string().contains("on gpu") && e.to_string().contains("on cpu"), "{e}");

    // a whole training step is one submission, and the steady state allocates nothing
    let cfg = common::TINY_GREY;
    let (s, w) = generate(&SynthConfig { frames: 6, width: 32, height: 16, channels: 1, seed: 4 }).unwrap();
    let (a, b) = (Domain::from_pixels(&s, [1, 16, 32]).unwrap(), Domain::from_pixels(&w, [1, 16, 32]).unwrap());
    let opts = TrainOptions { batch: 3, ..Default::default() };
    let mut t = Trainer::new(Gan::new(cfg, 1, Backend::Gpu).unwrap(), a, b, opts).unwrap();
    t.train_step().unwrap(); // first step: pipelines, Adam state, pool fill
    t.train_step().unwrap();
    let (subs, (bytes, _)) = (ctx.submissions(), ctx.memory());
    for _ in 0..3 {
        t.train_step().unwrap();
    }
    assert_eq!(ctx.submissions() - subs, 3, "a training step must be one submission");
    assert_eq!(ctx.memory().0, bytes, "training steps kept allocating device memory");
}
