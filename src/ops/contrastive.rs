//! The contrastive-descriptor ops over rows: L2 normalisation of `[N, D]` descriptors and
//! the softmax cross-entropy of `[N, M]` logits with index or multi-positive targets
//! (InfoNCE, supervised contrastive), and the multi-similarity loss of `[N, M]` similarities,
//! each with its gradient. The similarity matrix
//! between them is [`super::linear`]: `linear(a, b, None) = a·bᵀ`.

use super::{expect_shape, views, Views};
use crate::cpu;
/// The contrastive losses' pair semantics (positives, left-out entries, mining roles), defined
/// beside their CPU reference.
pub use crate::cpu::cross_entropy::{CeGeom, SoftmaxCrossEntropy, Targets};
pub use crate::cpu::multi_similarity::{MsGeom, MultiSimilarity, Role};
use crate::error::Result;
use crate::gpu;
use crate::profile;
use crate::shape;
use crate::tensor::{Storage, Tensor};

/// Row-wise L2 normalisation, PyTorch's `F.normalize(x, dim=1, eps=eps)`:
/// `y = x / max(‖x_row‖, eps)`; x: `[N, D]` → `[N, D]`. `eps > 0` and finite
/// ([`shape::L2_NORMALIZE_EPS`] is PyTorch's 1e-12): a zero row stays 0.
pub fn l2_normalize(x: &Tensor, eps: f32) -> Result<Tensor> {
    let (n, d) = shape::l2_normalize("l2_normalize", x.shape(), eps)?;
    let _p = profile::scope("l2_normalize", x.backend());
    Ok(match x.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(vec![n, d], cpu::l2_normalize::forward(v, d, eps)),
        Storage::Gpu(b) => Tensor::from_gpu(vec![n, d], gpu::l2_normalize::forward(gpu::context()?, b, n, d, eps)),
    })
}

/// Gradient of [`l2_normalize`] for upstream `g: [N, D]`: `(g − y·(g·y))/‖x‖` per row where
/// `‖x‖ ≥ eps`, else `g/eps`.
pub fn l2_normalize_backward(x: &Tensor, g: &Tensor, eps: f32) -> Result<Tensor> {
    const OP: &str = "l2_normalize backward";
    let (n, d) = shape::l2_normalize(OP, x.shape(), eps)?;
    expect_shape(OP, "grad_y", g, x.shape())?;
    let _p = profile::scope("l2_normalize", x.backend());
    Ok(match views(OP, &[("x", x), ("grad_y", g)])? {
        Views::Cpu(v) => Tensor::from_cpu(vec![n, d], cpu::l2_normalize::backward(v[0], v[1], d, eps)),
        Views::Gpu(v) => {
            Tensor::from_gpu(vec![n, d], gpu::l2_normalize::backward(gpu::context()?, v[0], v[1], n, d, eps))
        }
    })
}

/// Row-wise softmax cross-entropy → `[]`: the mean over the rows of logits `[N, M]` that
/// have positives of `−(1/|P_i|) Σ_{p ∈ P_i} log softmax(row i)[p]`, the softmax over the
/// columns the row includes. With [`Targets::Index`] it is PyTorch's
/// `F.cross_entropy(logits, targets)`. Numerically stable for any finite logits (the row's
/// max is subtracted). Targets out of range, repeated, on an excluded self-pair, or not
/// one per row are [`crate::Error::Shape`] errors, found before anything runs.
pub fn softmax_cross_entropy(logits: &Tensor, p: &SoftmaxCrossEntropy) -> Result<Tensor> {
    let g = p.geom("softmax_cross_entropy", logits.shape())?;
    let _p = profile::scope("cross_entropy", logits.backend());
    Ok(match logits.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(vec![], vec![cpu::cross_entropy::forward(v, &g)]),
        Storage::Gpu(b) => Tensor::from_gpu(vec![], gpu::cross_entropy::forward(gpu::context()?, b, &g)),
    })
}

/// Gradient of [`softmax_cross_entropy`] with respect to the logits times the upstream
/// `up: []`: `up·(softmax_ij − [j ∈ P_i]/|P_i|)/R` (R the rows with positives), 0 on
/// excluded entries and on rows without positives. `[N, M]`.
pub fn softmax_cross_entropy_backward(logits: &Tensor, p: &SoftmaxCrossEntropy, up: &Tensor) -> Result<Tensor> {
    const OP: &str = "softmax_cross_entropy backward";
    let g = p.geom(OP, logits.shape())?;
    expect_shape(OP, "upstream gradient", up, &[])?;
    let shape = logits.shape().to_vec();
    let _p = profile::scope("cross_entropy", logits.backend());
    Ok(match views(OP, &[("logits", logits), ("upstream gradient", up)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::cross_entropy::backward(v[0], &g, v[1][0])),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::cross_entropy::backward(gpu::context()?, v[0], &g, v[1])),
    })
}

/// The multi-similarity loss (Wang et al. 2019) of similarities `sim: [N, M]` → `[]` (see
/// [`MultiSimilarity`]): the mean over rows with positives of
/// `(1/α) log(1 + Σ_p e^{−α(S_ip − λ)}) + (1/β) log(1 + Σ_n e^{β(S_in − λ)})`, optionally over
/// mined pairs only. Stable for any finite input. Bad pairs or settings are
/// [`crate::Error::Shape`] errors, found before anything runs.
pub fn multi_similarity(sim: &Tensor, p: &MultiSimilarity) -> Result<Tensor> {
    let g = p.geom("multi_similarity", sim.shape())?;
    let _p = profile::scope("multi_similarity", sim.backend());
    Ok(match sim.storage() {
        Storage::Cpu(v) => Tensor::from_cpu(vec![], vec![cpu::multi_similarity::forward(v, &g)]),
        Storage::Gpu(b) => Tensor::from_gpu(vec![], gpu::multi_similarity::forward(gpu::context()?, b, &g)),
    })
}

/// Gradient of [`multi_similarity`] with respect to the similarities times the upstream
/// `up: []`; 0 on entries left out or not mined and on rows without positives. `[N, M]`.
pub fn multi_similarity_backward(sim: &Tensor, p: &MultiSimilarity, up: &Tensor) -> Result<Tensor> {
    const OP: &str = "multi_similarity backward";
    let g = p.geom(OP, sim.shape())?;
    expect_shape(OP, "upstream gradient", up, &[])?;
    let shape = sim.shape().to_vec();
    let _p = profile::scope("multi_similarity", sim.backend());
    Ok(match views(OP, &[("sim", sim), ("upstream gradient", up)])? {
        Views::Cpu(v) => Tensor::from_cpu(shape, cpu::multi_similarity::backward(v[0], &g, v[1][0])),
        Views::Gpu(v) => Tensor::from_gpu(shape, gpu::multi_similarity::backward(gpu::context()?, v[0], &g, v[1])),
    })
}
