//! Audited cases of the contrastive-descriptor ops (row-wise L2 normalisation, the softmax
//! cross-entropy and the multi-similarity loss), run on a backend through `ops` or through the f64 loops of
//! [`crate::cpu::direct_contrastive`].
//!
//! The shapes are a descriptor head's (a batch of 32, descriptors of 128, 256 and the
//! model's 512 features, 32 × 32 similarity logits over a temperature of 0.07, so up to
//! ±1/0.07) and awkward ones: rows longer than the 64-thread workgroup and not a multiple
//! of it, more rows than a workgroup, one column, large logits (an offset of 10⁴), a row
//! without positives. The targets cover InfoNCE (positive on the diagonal), NT-Xent over
//! one batch of two views (self-pairs excluded, the positive B away), and the supervised
//! contrastive form (every other sample with the same label), and the place term's route
//! window (positives within ±p, the pairs closer than q left out by excluded sets). The
//! multi-similarity cases take cosines in ±1 at the paper's settings, with and without its
//! mining, the same layouts, and a large offset (β(S − λ) up to 5·10⁴).

use super::cases::{Inputs, OpCase, Outputs};
use crate::cpu::direct_contrastive as direct;
use crate::ops;
use crate::ops::{MultiSimilarity, SoftmaxCrossEntropy, Targets};
use crate::tensor::{Backend, Tensor};
use crate::Result;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A contrastive op, its input shape and parameters.
#[derive(Clone, Debug)]
pub enum ContrastiveCase {
    /// x `[N, D]`, rows scaled by factors that cycle through 1, 0.3, 2.5.
    L2Normalize { x: Vec<usize>, eps: f32 },
    /// logits `[N, M]` ~ U(−amp, amp) + offset.
    SoftmaxCrossEntropy { logits: Vec<usize>, p: SoftmaxCrossEntropy, amp: f32, offset: f32 },
    /// similarities `[N, M]` ~ U(−amp, amp) + offset.
    MultiSimilarity { sim: Vec<usize>, p: MultiSimilarity, amp: f32, offset: f32 },
}

/// Row factors of the L2 normalisation cases: norms that differ from row to row.
const ROW_SCALES: [f32; 3] = [1.0, 0.3, 2.5];

impl ContrastiveCase {
    /// The op's name, as the tape method: `l2_normalize`, `softmax_cross_entropy`,
    /// `multi_similarity`.
    pub fn op_name(&self) -> &'static str {
        match self {
            ContrastiveCase::L2Normalize { .. } => "l2_normalize",
            ContrastiveCase::SoftmaxCrossEntropy { .. } => "softmax_cross_entropy",
            ContrastiveCase::MultiSimilarity { .. } => "multi_similarity",
        }
    }

    /// The input shape.
    pub fn x(&self) -> &[usize] {
        match self {
            ContrastiveCase::L2Normalize { x, .. } => x,
            ContrastiveCase::SoftmaxCrossEntropy { logits, .. } => logits,
            ContrastiveCase::MultiSimilarity { sim, .. } => sim,
        }
    }

    /// Shapes and parameters for the audit table.
    pub fn describe(&self) -> String {
        match self {
            ContrastiveCase::L2Normalize { x, eps } => format!("x{x:?} eps {eps:e}"),
            ContrastiveCase::SoftmaxCrossEntropy { logits, p, amp, offset } => {
                format!("logits{logits:?} {} ±{amp}{}", pairs(p), shift(*offset))
            }
            ContrastiveCase::MultiSimilarity { sim, p, amp, offset } => format!(
                "sim{sim:?} {} α{} β{} λ{}{} ±{amp}{}",
                pairs(&p.pairs),
                p.alpha,
                p.beta,
                p.base,
                p.mining.map(|e| format!(" ε{e}")).unwrap_or_default(),
                shift(*offset)
            ),
        }
    }

    /// Seeded inputs: x and the upstream gradient (`[N, D]` or the loss's `[]`).
    pub fn make_inputs(&self, rng: &mut ChaCha8Rng) -> Inputs {
        match self {
            ContrastiveCase::L2Normalize { x, .. } => {
                let d = x[1];
                let xv = (0..x[0] * d).map(|i| rng.gen_range(-1.0f32..1.0) * ROW_SCALES[(i / d) % 3]).collect();
                Inputs {
                    x: xv,
                    grad_y: (0..x[0] * d).map(|_| rng.gen_range(-1.0f32..1.0)).collect(),
                    ..Default::default()
                }
            }
            ContrastiveCase::SoftmaxCrossEntropy { logits: s, amp, offset, .. }
            | ContrastiveCase::MultiSimilarity { sim: s, amp, offset, .. } => Inputs {
                x: (0..s[0] * s[1]).map(|_| rng.gen_range(-1.0f32..1.0) * amp + offset).collect(),
                grad_y: vec![rng.gen_range(0.5f32..2.0)],
                ..Default::default()
            },
        }
    }
}

/// Forward (`y`) and backward (`grad_x`) of `case` on `backend`.
pub fn on_backend(case: &ContrastiveCase, inp: &Inputs, backend: Backend) -> Result<Outputs<f32>> {
    let x = Tensor::new(case.x(), inp.x.clone(), backend)?;
    let (y, gx) = match case {
        ContrastiveCase::L2Normalize { eps, .. } => {
            let y = ops::l2_normalize(&x, *eps)?;
            let g = Tensor::new(y.shape(), inp.grad_y.clone(), backend)?;
            (y, ops::l2_normalize_backward(&x, &g, *eps)?)
        }
        ContrastiveCase::SoftmaxCrossEntropy { p, .. } => {
            let y = ops::softmax_cross_entropy(&x, p)?;
            let g = Tensor::new(&[], inp.grad_y.clone(), backend)?;
            (y, ops::softmax_cross_entropy_backward(&x, p, &g)?)
        }
        ContrastiveCase::MultiSimilarity { p, .. } => {
            let y = ops::multi_similarity(&x, p)?;
            let g = Tensor::new(&[], inp.grad_y.clone(), backend)?;
            (y, ops::multi_similarity_backward(&x, p, &g)?)
        }
    };
    let v = Tensor::to_vec_many(&[&y, &gx])?;
    Ok(vec![("y", v[0].clone()), ("grad_x", v[1].clone())])
}

/// The forward of `case` through the f64 loops (finite differences perturb `x`).
pub fn direct_forward(case: &ContrastiveCase, x: &[f64]) -> Result<Vec<f64>> {
    Ok(match case {
        ContrastiveCase::L2Normalize { x: s, eps } => direct::l2_normalize(x, s[1], *eps as f64),
        ContrastiveCase::SoftmaxCrossEntropy { logits, p, .. } => {
            vec![direct::softmax_cross_entropy(x, &p.geom("softmax_cross_entropy", logits)?, 1.0).0]
        }
        ContrastiveCase::MultiSimilarity { sim, p, .. } => {
            vec![direct::multi_similarity(x, &p.geom("multi_similarity", sim)?, 1.0).0]
        }
    })
}

/// Forward and backward of `case` through the f64 loops.
pub fn direct(case: &ContrastiveCase, inp: &Inputs) -> Result<Outputs<f64>> {
    let w = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<f64>>();
    let (x, g) = (w(&inp.x), w(&inp.grad_y));
    Ok(match case {
        ContrastiveCase::L2Normalize { x: s, eps } => vec![
            ("y", direct::l2_normalize(&x, s[1], *eps as f64)),
            ("grad_x", direct::l2_normalize_backward(&x, &g, s[1], *eps as f64)),
        ],
        ContrastiveCase::SoftmaxCrossEntropy { logits, p, .. } => {
            let (loss, dx) = direct::softmax_cross_entropy(&x, &p.geom("softmax_cross_entropy", logits)?, g[0]);
            vec![("y", vec![loss]), ("grad_x", dx)]
        }
        ContrastiveCase::MultiSimilarity { sim, p, .. } => {
            let (loss, dx) = direct::multi_similarity(&x, &p.geom("multi_similarity", sim)?, g[0]);
            vec![("y", vec![loss]), ("grad_x", dx)]
        }
    })
}

/// A pair layout for the audit table: `index` or `sets`, `no-self`, `excluded k`.
fn pairs(p: &SoftmaxCrossEntropy) -> String {
    format!(
        "{}{}{}",
        match p.targets {
            Targets::Index(_) => "index",
            Targets::Sets(_) => "sets",
        },
        if p.exclude_self { " no-self" } else { "" },
        match &p.excluded {
            Some(ex) => format!(" excluded {}", ex.iter().map(Vec::len).sum::<usize>()),
            None => String::new(),
        }
    )
}

fn shift(offset: f32) -> String {
    if offset != 0.0 {
        format!(" +{offset}")
    } else {
        String::new()
    }
}

/// NT-Xent's targets over one batch of two views `[v1; v2]` of `b` samples each: row i's
/// positive is its other view, i ± b (self-pairs are excluded).
pub fn two_view_targets(b: usize) -> Vec<usize> {
    (0..2 * b).map(|i| (i + b) % (2 * b)).collect()
}

/// Supervised contrastive positives for `labels`: every other sample with the same label.
pub fn same_label_sets(labels: &[usize]) -> Vec<Vec<usize>> {
    (0..labels.len()).map(|i| (0..labels.len()).filter(|&j| j != i && labels[j] == labels[i]).collect()).collect()
}

/// The place term's rule over row frames `0..n` against column frames `0..m`: positives
/// within ±`p`, the pairs closer than `q` but not positive left out. (positives, excluded).
pub fn window_sets(n: usize, m: usize, p: usize, q: usize) -> (Vec<Vec<usize>>, Vec<Vec<usize>>) {
    let near = |i: usize, lo: usize, hi: usize| (0..m).filter(move |&j| (lo..=hi).contains(&i.abs_diff(j)));
    (0..n).map(|i| (near(i, 0, p).collect(), near(i, p + 1, q - 1).collect())).unzip()
}

/// A multi-similarity case with similarities `[n, m]` ~ U(−amp, amp) + offset.
fn ms(n: usize, m: usize, p: MultiSimilarity, amp: f32, offset: f32) -> ContrastiveCase {
    ContrastiveCase::MultiSimilarity { sim: vec![n, m], p, amp, offset }
}

/// A cross-entropy case with logits `[n, m]` ~ U(−amp, amp) + offset.
fn ce(n: usize, m: usize, p: SoftmaxCrossEntropy, amp: f32, offset: f32) -> ContrastiveCase {
    ContrastiveCase::SoftmaxCrossEntropy { logits: vec![n, m], p, amp, offset }
}

/// The descriptor head's cases and the awkward ones (see the module's notes), with the
/// similarity matrices `a·bᵀ` as the [`OpCase::Linear`] cases they are (b as the weight).
pub fn cases() -> Vec<(String, OpCase)> {
    let sim = |n: usize, m: usize, d: usize| OpCase::Linear { x: vec![n, d], weight: vec![m, d], bias: false };
    let mut v = vec![
        ("similarity 32x128 32x128".to_string(), sim(32, 32, 128)),
        ("similarity 32x256 32x256".to_string(), sim(32, 32, 256)),
        ("similarity odd 5x37 7x37".to_string(), sim(5, 7, 37)),
    ];
    v.extend(contrastive_cases().into_iter().map(|(name, c)| (name, OpCase::Contrastive(c))));
    v
}

fn contrastive_cases() -> Vec<(String, ContrastiveCase)> {
    let l2 = |n: usize, d: usize| ContrastiveCase::L2Normalize { x: vec![n, d], eps: crate::shape::L2_NORMALIZE_EPS };
    let inv_t = 1.0 / 0.07;
    let labels: Vec<usize> = (0..32).map(|i| i % 5).collect();
    // a label only row 6 has: an anchor without positives, left out of the mean
    let mut lonely = labels[..9].to_vec();
    lonely[6] = 99;
    vec![
        ("l2 descriptors 32x128".into(), l2(32, 128)),
        ("l2 descriptors 32x256".into(), l2(32, 256)),
        ("l2 fc1 features 32x512".into(), l2(32, 512)),
        ("l2 odd 5x37".into(), l2(5, 37)),
        ("l2 row 65 past wg".into(), l2(3, 65)),
        ("l2 70 rows of 3".into(), l2(70, 3)),
        ("l2 1x1".into(), l2(1, 1)),
        ("l2 long rows 2x1000".into(), l2(2, 1000)),
        ("infonce 32x32".into(), ce(32, 32, SoftmaxCrossEntropy::index((0..32).collect()), inv_t, 0.0)),
        (
            "nt-xent 2x16 no self".into(),
            ce(32, 32, SoftmaxCrossEntropy::index(two_view_targets(16)).excluding_self(), inv_t, 0.0),
        ),
        (
            "supcon 32 labels no self".into(),
            ce(32, 32, SoftmaxCrossEntropy::sets(same_label_sets(&labels)).excluding_self(), inv_t, 0.0),
        ),
        ("ce odd 5x7".into(), ce(5, 7, SoftmaxCrossEntropy::index(vec![3, 0, 6, 6, 1]), 3.0, 0.0)),
        ("ce logits 1e4".into(), ce(4, 9, SoftmaxCrossEntropy::index(vec![8, 0, 4, 2]), 50.0, 1e4)),
        ("ce 3x130 past wg".into(), ce(3, 130, SoftmaxCrossEntropy::index(vec![129, 64, 0]), 4.0, 0.0)),
        ("ce 70 rows 1 col".into(), ce(70, 1, SoftmaxCrossEntropy::index(vec![0; 70]), 2.0, 0.0)),
        (
            "supcon lonely row 9x9".into(),
            ce(9, 9, SoftmaxCrossEntropy::sets(same_label_sets(&lonely)).excluding_self(), 5.0, 0.0),
        ),
        ("place window 32x32 excluded".into(), {
            let (pos, ex) = window_sets(32, 32, 1, 4);
            ce(32, 32, SoftmaxCrossEntropy::sets(pos).excluding(ex), 10.0, 0.0)
        }),
        (
            // left out past the workgroup's 64 columns, beside the self-pair, and a row
            // whose every column but its positive is left out
            "ce excluded 4x70 no self".into(),
            ce(
                4,
                70,
                SoftmaxCrossEntropy::sets(vec![vec![69], vec![0, 64], vec![5], vec![]]).excluding_self().excluding(
                    vec![
                        vec![68, 63, 2],
                        (2..70).filter(|&j| j != 64).collect(),
                        (0..70).filter(|&j| j != 5).collect(),
                        vec![1],
                    ],
                ),
                4.0,
                1.0,
            ),
        ),
        ("ms place window 32x32 mined".into(), {
            let (pos, ex) = window_sets(32, 32, 1, 4);
            ms(32, 32, MultiSimilarity::paper(SoftmaxCrossEntropy::sets(pos).excluding(ex), true), 1.0, 0.0)
        }),
        ("ms place window 32x32".into(), {
            let (pos, ex) = window_sets(32, 32, 1, 4);
            ms(32, 32, MultiSimilarity::paper(SoftmaxCrossEntropy::sets(pos).excluding(ex), false), 1.0, 0.0)
        }),
        (
            "ms labels 32 no self mined".into(),
            ms(
                32,
                32,
                MultiSimilarity::paper(SoftmaxCrossEntropy::sets(same_label_sets(&labels)).excluding_self(), true),
                1.0,
                0.0,
            ),
        ),
        (
            "ms 3x130 past wg mined".into(),
            ms(
                3,
                130,
                MultiSimilarity::paper(SoftmaxCrossEntropy::sets(vec![vec![129, 64], vec![0], vec![70, 5, 127]]), true),
                1.0,
                0.0,
            ),
        ),
        (
            "ms 70 rows 2 cols".into(),
            ms(
                70,
                2,
                MultiSimilarity::paper(SoftmaxCrossEntropy::index((0..70).map(|i| i % 2).collect()), false),
                1.0,
                0.0,
            ),
        ),
        (
            // β(S − λ) up to 5·10⁴: only the max taken out keeps e^z finite
            "ms large 4x9 +1e3".into(),
            ms(4, 9, MultiSimilarity::paper(SoftmaxCrossEntropy::index(vec![8, 0, 4, 2]), true), 50.0, 1e3),
        ),
        (
            // a row whose every other column is left out (no negative: no positive kept), a
            // row without positives, left out past the workgroup's 64 columns
            "ms excluded 4x70 mined".into(),
            ms(
                4,
                70,
                MultiSimilarity {
                    alpha: 3.0,
                    beta: 20.0,
                    base: 0.2,
                    ..MultiSimilarity::paper(
                        SoftmaxCrossEntropy::sets(vec![vec![69], vec![0, 64], vec![5], vec![]])
                            .excluding_self()
                            .excluding(vec![
                                vec![68, 63, 2],
                                (2..70).filter(|&j| j != 64).collect(),
                                (0..70).filter(|&j| j != 5).collect(),
                                vec![1],
                            ]),
                        true,
                    )
                },
                1.0,
                0.0,
            ),
        ),
        (
            "ce sets 6x11 no self".into(),
            ce(
                6,
                11,
                SoftmaxCrossEntropy::sets(vec![vec![1, 10], vec![0], vec![], vec![4, 5, 6, 0], vec![3], vec![10]])
                    .excluding_self(),
                3.0,
                -2.0,
            ),
        ),
    ]
}
