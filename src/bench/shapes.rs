//! The kernel shapes of one model (the coupled GANs of `nn::model`) at one batch
//! size, each distinct shape once, with the layers it serves.
//!
//! All four nets share the encoder's shapes (enc1..enc4) and both generators the
//! decoder's (dec1..dec4), so a layer name stands for every net that has it.
//! Batch-norm and activation shapes repeat between the encoder and the decoder
//! (enc2 and dec2 both give `[N, 2w, H/4, W/4]`); those are merged.

use crate::nn::model::ModelConfig;

/// One op at one shape.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Op {
    /// conv2d k4 s2 p1 without bias: x `[N, C_in, H, W]`, weight `[C_out, C_in, 4, 4]`.
    Conv2d { x: [usize; 4], weight: [usize; 4] },
    /// conv_transpose2d k4 s2 p1: x `[N, C_in, H, W]`, weight `[C_in, C_out, 4, 4]`.
    ConvTranspose2d { x: [usize; 4], weight: [usize; 4], bias: bool },
    /// Batch norm in training mode over `[N, C, H, W]`.
    BatchNorm2d { x: [usize; 4] },
    /// Leaky ReLU (ReLU is the same kernel with slope 0) over any shape.
    LeakyRelu { x: Vec<usize> },
    /// Linear with bias: x `[n, inputs]`, weight `[outputs, inputs]`.
    Linear { n: usize, inputs: usize, outputs: usize },
}

impl Op {
    /// Shapes and parameters, as the table and the JSON `shape` show them.
    pub fn describe(&self) -> String {
        match self {
            Op::Conv2d { x, weight } => format!("x{x:?} w{weight:?} s2 p1"),
            Op::ConvTranspose2d { x, weight, bias } => {
                format!("x{x:?} w{weight:?} s2 p1{}", if *bias { " +b" } else { "" })
            }
            Op::BatchNorm2d { x } => format!("x{x:?} train"),
            Op::LeakyRelu { x } => format!("x{x:?}"),
            Op::Linear { n, inputs, outputs } => format!("x[{n}, {inputs}] w[{outputs}, {inputs}] +b"),
        }
    }
}

/// A distinct op shape and the layers of the model that run it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KernelShape {
    pub op: Op,
    /// Layer names (`enc1`, `dec3 relu`, `fc1`, …), in model order.
    pub layers: Vec<String>,
}

fn push(v: &mut Vec<KernelShape>, op: Op, layer: String) {
    match v.iter_mut().find(|k| k.op == op) {
        Some(k) => k.layers.push(layer),
        None => v.push(KernelShape { op, layers: vec![layer] }),
    }
}

/// Every distinct conv, conv-transpose, batch-norm, leaky-ReLU and fc1 shape of the
/// model `cfg` at `batch` images, convs first, in model order.
pub fn model_kernels(cfg: &ModelConfig, batch: usize) -> Vec<KernelShape> {
    let (n, w) = (batch, cfg.base_channels);
    let (h0, w0) = (cfg.image_height, cfg.image_width);
    let ch = [cfg.image_channels, w, 2 * w, 4 * w, 8 * w];
    // spatial size after i stride-2 layers
    let at = |i: usize| (h0 >> i, w0 >> i);
    let mut convs = Vec::new();
    let mut bns = Vec::new();
    let mut acts = Vec::new();
    for i in 0..4 {
        let ((hi, wi), (ho, wo)) = (at(i), at(i + 1));
        let layer = format!("enc{}", i + 1);
        let x = [n, ch[i], hi, wi];
        push(&mut convs, Op::Conv2d { x, weight: [ch[i + 1], ch[i], 4, 4] }, layer.clone());
        let y = [n, ch[i + 1], ho, wo];
        if i > 0 {
            push(&mut bns, Op::BatchNorm2d { x: y }, layer.clone());
        }
        push(&mut acts, Op::LeakyRelu { x: y.to_vec() }, layer);
    }
    // dec1..dec3: 8w → 4w → 2w → w, then dec4: w → C with bias, back to H × W
    for i in 0..4 {
        let (c_in, c_out) = (ch[4 - i], ch[3 - i]);
        let ((hi, wi), (ho, wo)) = (at(4 - i), at(3 - i));
        let layer = format!("dec{}", i + 1);
        let x = [n, c_in, hi, wi];
        push(&mut convs, Op::ConvTranspose2d { x, weight: [c_in, c_out, 4, 4], bias: i == 3 }, layer.clone());
        if i < 3 {
            let y = [n, c_out, ho, wo];
            push(&mut bns, Op::BatchNorm2d { x: y }, layer.clone());
            push(&mut acts, Op::LeakyRelu { x: y.to_vec() }, format!("{layer} relu"));
        }
    }
    let fc1 = Op::Linear { n, inputs: cfg.flat_dim(), outputs: cfg.feature_dim };
    push(&mut acts, Op::LeakyRelu { x: vec![n, cfg.feature_dim] }, "fc1".into());
    let mut all = convs;
    all.extend(bns);
    all.extend(acts);
    all.push(KernelShape { op: fc1, layers: vec!["fc1".into()] });
    all
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_model_shapes_are_distinct_and_merged() {
        let cfg = crate::bench::BenchConfig::default().model; // the paper's: 3×64×64, base 64, F 512
        let k = model_kernels(&cfg, 16);
        let count = |f: fn(&Op) -> bool| k.iter().filter(|s| f(&s.op)).count();
        assert_eq!(count(|o| matches!(o, Op::Conv2d { .. })), 4);
        assert_eq!(count(|o| matches!(o, Op::ConvTranspose2d { .. })), 4);
        // enc2..enc4 and dec1..dec3 give four distinct shapes: enc2 = dec2, enc3 = dec1
        assert_eq!(count(|o| matches!(o, Op::BatchNorm2d { .. })), 4);
        // enc1..enc4 (dec3's ReLU shares enc1's shape, …) and fc1's [N, F]
        assert_eq!(count(|o| matches!(o, Op::LeakyRelu { .. })), 5);
        assert_eq!(count(|o| matches!(o, Op::Linear { .. })), 1);
        let bn_enc3 = k.iter().find(|s| s.op == Op::BatchNorm2d { x: [16, 256, 8, 8] }).unwrap();
        assert_eq!(bn_enc3.layers, ["enc3", "dec1"]);
        let dec4 = k.iter().find(|s| s.layers == ["dec4"]).unwrap();
        assert_eq!(dec4.op, Op::ConvTranspose2d { x: [16, 64, 32, 32], weight: [64, 3, 4, 4], bias: true });
        assert!(k.contains(&KernelShape {
            op: Op::Linear { n: 16, inputs: 512 * 4 * 4, outputs: 512 },
            layers: vec!["fc1".into()]
        }));
    }
}
