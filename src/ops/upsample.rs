//! Nearest-neighbour 2× upsampling, forward and backward, on `[N, C, H, W]`.

use super::augment::dims4;
use crate::cpu;
use crate::error::{shape_err, Result};
use crate::gpu;
use crate::tensor::{Storage, Tensor};

/// Nearest-neighbour 2× upsampling: `[N, C, H, W] → [N, C, 2H, 2W]`,
/// `y[n,c,i,j] = x[n,c,⌊i/2⌋,⌊j/2⌋]` (for resize-convolution decoders).
pub fn upsample_nearest2x(x: &Tensor) -> Result<Tensor> {
    let [n, c, h, w] = dims4("upsample_nearest2x", x)?;
    let shape = vec![n, c, 2 * h, 2 * w];
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu::upsample::nearest2x(v, h, w)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::upsample::nearest2x(gpu::context()?, b, h, w)),
    })
}

/// Gradient of [`upsample_nearest2x`]: `g: [N, C, 2H, 2W] → [N, C, H, W]`, the sum of
/// each 2×2 block.
pub fn upsample_nearest2x_backward(g: &Tensor) -> Result<Tensor> {
    const OP: &str = "upsample_nearest2x backward";
    let [n, c, h2, w2] = dims4(OP, g)?;
    if h2 % 2 != 0 || w2 % 2 != 0 {
        return shape_err(OP, format!("grad_y must be [N, C, 2H, 2W] (even height and width), got {:?}", g.shape()));
    }
    let (h, w) = (h2 / 2, w2 / 2);
    let shape = vec![n, c, h, w];
    Ok(match g.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(shape, cpu::upsample::nearest2x_backward(v, h, w)),
        Storage::Gpu(b) => Tensor::from_gpu(shape, gpu::upsample::nearest2x_backward(gpu::context()?, b, h, w)),
    })
}
