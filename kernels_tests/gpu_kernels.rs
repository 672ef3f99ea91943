//! Every WGSL kernel against the CPU reference, forward and backward, at the
//! model's shapes (a batch slice of 2) and at awkward ones. Tolerance per tensor:
//! max|gpu − cpu| ≤ 1e-5 + 1e-4·max|cpu| (batch-norm gradients: rtol 1e-3), the
//! worst element reported on failure.

mod common;

use common::{assert_rows, cases_of, check_cases, gpu_available};
use loopgan::audit::cases::OpCase;
use loopgan::audit::Tol;
use loopgan::shape::{Conv2d, Mode};
use loopgan::{ops, Backend, Tensor};

const BATCH: usize = 2;

#[test]
fn conv2d_matches_cpu() {
    common::poison_pool();
    if gpu_available() {
        let cases = cases_of("conv2d", BATCH);
        assert!(cases.len() >= 12, "model and awkward conv cases");
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

#[test]
fn conv_transpose2d_matches_cpu() {
    common::poison_pool();
    if gpu_available() {
        assert_rows(&check_cases(&cases_of("conv_transpose2d", BATCH), Backend::Gpu));
    }
}

#[test]
fn batch_norm2d_matches_cpu() {
    common::poison_pool();
    if gpu_available() {
        assert_rows(&check_cases(&cases_of("batch_norm2d", BATCH), Backend::Gpu));
    }
}

#[test]
fn leaky_relu_matches_cpu() {
    common::poison_pool();
    if gpu_available() {
        assert_rows(&check_cases(&cases_of("leaky_relu", BATCH), Backend::Gpu));
    }
}

#[test]
fn linear_matches_cpu() {
    common::poison_pool();
    if gpu_available() {
        let cases = cases_of("linear", BATCH);
        assert!(cases.len() >= 4, "fc1, fc2 and awkward linear cases");
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

#[test]
fn elementwise_losses_and_reductions_match_cpu() {
    common::poison_pool();
    if gpu_available() {
        let mut cases = Vec::new();
        for op in ["tanh", "sigmoid", "sum", "mean", "mse", "bce_with_logits"] {
            let c = cases_of(op, BATCH);
            assert!(!c.is_empty(), "no {op} case");
            cases.extend(c);
        }
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

#[test]
fn optimizers_match_cpu() {
    common::poison_pool();
    if gpu_available() {
        let cases: Vec<_> = cases_of("adam", BATCH).into_iter().chain(cases_of("sgd", BATCH)).collect();
        assert_eq!(cases.len(), 2);
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

/// The layer the note's GFLOP/s figures are for, at the full batch of 64 (forward and
/// both gradients), and the first layer's weight gradient at batch 16, whose long
/// reduction (16·32·32) exercises the split-K path.
#[test]
fn conv2d_full_batch_layers_match_cpu() {
    common::poison_pool();
    if gpu_available() {
        let conv = |n, ci, h, co| OpCase::Conv2d {
            x: vec![n, ci, h, h],
            weight: vec![co, ci, 4, 4],
            bias: false,
            p: Conv2d::new(2, 1),
        };
        let cases = vec![
            ("enc3 batch 64".to_string(), conv(64, 128, 16, 256)),
            ("enc1 batch 16".to_string(), conv(16, 3, 64, 64)),
        ];
        assert_rows(&check_cases(&cases, Backend::Gpu));
    }
}

/// gemm.wgsl's every tile variant (not only the one this adapter's convs use) against a
/// direct sum, at awkward sizes: m, n not multiples of 4, padding columns full of NaN
/// (they must never reach a stored output), split-K with a short last chunk, a bias,
/// r = 1, and the conv epilogue (n = (image, pixel) into [batch, m, plane]).
#[test]
fn gemm_variants_match_direct_sum() {
    common::poison_pool();
    use loopgan::gpu::gemm::{gemm_into, Block, Dims, OutMap};
    if !gpu_available() {
        return;
    }
    let ctx = loopgan::gpu::context().unwrap();
    // (m, n, r, splits, chunk, bias, plane): plane > 0 selects the conv epilogue
    let shapes: [(usize, usize, usize, usize, usize, bool, usize); 6] = [
        (37, 53, 19, 1, 19, false, 0),
        // more than one 64 × 64 workgroup tile each way, a reduction not a multiple of 16
        (130, 150, 41, 1, 41, true, 0),
        (5, 3, 1, 1, 1, true, 0),
        (1, 70, 300, 3, 128, false, 0),
        (19, 30, 7, 2, 4, true, 6),
        (64, 64, 64, 1, 64, false, 0),
    ];
    for block in Block::ALL {
        for &(m, n, r, splits, chunk, has_bias, plane) in &shapes {
            let (mp, np) =
                (m.div_ceil(block.m_align()) * block.m_align(), n.div_ceil(block.n_align()) * block.n_align());
            let val = |i: usize, s: usize| ((i * 7919 + s) % 211) as f32 / 105.0 - 1.0;
            let fill = |w: usize, cols: usize, s: usize| -> Vec<f32> {
                (0..r * w).map(|i| if i % w < cols { val(i, s) } else { f32::NAN }).collect()
            };
            let (a, b) = (fill(mp, m, 1), fill(np, n, 2));
            let bias: Vec<f32> = (0..m).map(|i| val(i, 3)).collect();
            let map = if plane > 0 {
                OutMap { m_stride: plane, n_div: plane, n_q_stride: m * plane, split_stride: m * n }
            } else {
                OutMap::row_major(m, n)
            };
            let (ga, gb, gbias) = (ctx.upload(&a), ctx.upload(&b), ctx.upload(&bias));
            let out = ctx.alloc(splits * m * n);
            let d = Dims { m, n, r, mp, np };
            gemm_into(ctx, block, d, &ga, &gb, has_bias.then_some(&gbias), map, (splits, chunk), &out);
            let got = ctx.download(&out).unwrap();
            // every stored output beside the direct sum it should hold
            let (mut stored, mut want) = (Vec::new(), Vec::new());
            for s in 0..splits {
                for i in 0..m {
                    for j in 0..n {
                        let rs = (s * chunk)..((s + 1) * chunk).min(r);
                        let mut sum: f32 = rs.map(|k| a[k * mp + i] * b[k * np + j]).sum();
                        if has_bias {
                            sum += bias[i];
                        }
                        let at =
                            s * map.split_stride + i * map.m_stride + (j / map.n_div) * map.n_q_stride + j % map.n_div;
                        stored.push(got[at]);
                        want.push(sum);
                    }
                }
            }
            common::assert_close(
                &format!("{block:?} m {m} n {n} r {r} splits {splits}"),
                &stored,
                &want,
                Tol::new(1e-5, 1e-4),
            );
        }
    }
}

/// The implicit-GEMM / gather kernels (`LOOPGAN_CONV=direct`) agree with the default
/// explicit-GEMM ones, which the tests above check against the CPU reference, on every
/// primitive at awkward geometries (batch 1, odd sizes and channels, stride 2 padding 0,
/// 1×1 spatial, stride 3) — both variants pass the same checks.
#[test]
fn direct_conv_kernels_match_gemm_ones() {
    common::poison_pool();
    use loopgan::gpu::conv;
    use loopgan::shape::ConvGeom;
    if !gpu_available() {
        return;
    }
    let ctx = loopgan::gpu::context().unwrap();
    // (x shape, c_out, k, stride, padding)
    let cases = [
        ([1, 5, 9, 11], 7, 3, 2, 0),
        ([2, 13, 9, 7], 19, 4, 2, 1),
        ([3, 6, 1, 1], 9, 1, 1, 0),
        ([2, 3, 11, 13], 6, 5, 3, 2),
        ([2, 16, 8, 8], 32, 4, 2, 1),
    ];
    for (xs, c_out, k, s, p) in cases {
        let g = ConvGeom::conv2d(&xs, &[c_out, xs[1], k, k], None, &Conv2d::new(s, p)).unwrap();
        let vals = |n: usize, seed: usize| -> Vec<f32> {
            (0..n).map(|i| ((i * 7919 + seed) % 97) as f32 / 48.0 - 1.0).collect()
        };
        let x = ctx.upload(&vals(g.image_shape().iter().product(), 1));
        let w = ctx.upload(&vals(g.weight_shape().iter().product(), 2));
        let dy = ctx.upload(&vals(g.out_shape().iter().product(), 3));
        let bo = ctx.upload(&vals(g.c_out, 4));
        let bi = ctx.upload(&vals(g.c_in, 5));
        let pairs = [
            ("forward", conv::forward(ctx, &g, &x, &w, Some(&bo)), conv::direct_forward(ctx, &g, &x, &w, Some(&bo))),
            (
                "backward_data",
                conv::backward_data(ctx, &g, &dy, &w, Some(&bi)),
                conv::direct_backward_data(ctx, &g, &dy, &w, Some(&bi)),
            ),
            (
                "backward_filter",
                conv::backward_filter(ctx, &g, &x, &dy),
                conv::direct_backward_filter(ctx, &g, &x, &dy),
            ),
        ];
        for (what, gemm, direct) in pairs {
            // the explicit-GEMM result is the reference: the tests above check it against the CPU
            let (gemm, direct) = (ctx.download(&gemm).unwrap(), ctx.download(&direct).unwrap());
            common::assert_close(&format!("{what} {g:?}"), &direct, &gemm, Tol::new(1e-5, 1e-4));
        }
    }
}

fn bits(t: &Tensor) -> Vec<u32> {
    t.to_vec().unwrap().iter().map(|v| v.to_bits()).collect()
}

/// Reductions use no float atomics: the same inputs give the same bits every time.
#[test]
fn reductions_are_deterministic() {
    common::poison_pool();
    if !gpu_available() {
        return;
    }
    let n = 8 * 3 * 32 * 32;
    let xs: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1013) as f32 / 101.0 - 5.0).collect();
    let x = Tensor::new(&[8, 3, 32, 32], xs, Backend::Gpu).unwrap();
    let w =
        Tensor::new(&[16, 3, 4, 4], (0..768).map(|i| (i % 17) as f32 / 17.0 - 0.5).collect(), Backend::Gpu).unwrap();
    let p = Conv2d::new(2, 1);
    let y = ops::conv2d(&x, &w, None, &p).unwrap();
    let dy = Tensor::new(y.shape(), vec![0.25; y.numel()], Backend::Gpu).unwrap();
    let run = || {
        let g = ops::conv2d_backward(&x, &w, &dy, true, &p).unwrap();
        let (gamma, beta) =
            (Tensor::new(&[3], vec![1.0; 3], Backend::Gpu).unwrap(), Tensor::zeros(&[3], Backend::Gpu).unwrap());
        let (mut rm, mut rv) =
            (Tensor::zeros(&[3], Backend::Gpu).unwrap(), Tensor::new(&[3], vec![1.0; 3], Backend::Gpu).unwrap());
        let (yb, saved) =
            ops::batch_norm2d(&x, &gamma, &beta, &mut rm, &mut rv, &Default::default(), Mode::Train).unwrap();
        let gb = ops::batch_norm2d_backward(&x, &x, &gamma, &saved, Mode::Train).unwrap();
        [bits(&g.weight), bits(g.bias.as_ref().unwrap()), bits(&yb), bits(&gb.weight), bits(&gb.x), bits(&rv)]
    };
    assert_eq!(run(), run());
}

/// The fused batch norm + leaky ReLU on the GPU against the CPU backend:
/// max|gpu − cpu| ≤ 1e-5 + 1e-4·max|cpu| (the gradients: rtol 1e-3).
#[test]
fn fused_batch_norm_activation_matches_cpu() {
    common::poison_pool();
    if !gpu_available() {
        return;
    }
    for (shape, slope, mode) in common::BN_ACT_CASES {
        let gpu = common::bn_act(Backend::Gpu, shape, slope, mode, true);
        let cpu = common::bn_act(Backend::Cpu, shape, slope, mode, true);
        for (i, name) in ["y", "dx", "dgamma", "dbeta", "running_mean", "running_var"].iter().enumerate() {
            let rtol = if (1..4).contains(&i) { 1e-3 } else { 1e-4 };
            common::assert_close(
                &format!("{shape:?} slope {slope} {mode:?}: {name}"),
                &gpu[i],
                &cpu[i],
                Tol::new(1e-5, rtol),
            );
        }
    }
}
