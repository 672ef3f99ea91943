//! Launchers for linear.wgsl: the fully connected layer's three GEMMs.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/linear.wgsl");
pub const MATMUL: Kernel = Kernel { file: "linear.wgsl", source: SRC, entry: "matmul" };

/// Mirrors `Params` in linear.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    m: u32,
    n: u32,
    k: u32,
    has_bias: u32,
    a_i: u32,
    a_k: u32,
    b_k: u32,
    b_j: u32,
    groups_x: u32,
    _p: [u32; 3],
}

/// `C[m, n] = A(i, k)·B(k, j)` with element strides `a = (a_i, a_k)`, `b = (b_k, b_j)`.
fn matmul(
    ctx: &GpuContext,
    (m, n, k): (usize, usize, usize),
    a: (&GpuBuffer, usize, usize),
    b: (&GpuBuffer, usize, usize),
    bias: Option<&GpuBuffer>,
) -> GpuBuffer {
    let c = ctx.alloc(m * n);
    let (gx, gz) = split_groups(n.div_ceil(4).div_ceil(16));
    let u = |v: usize| v as u32;
    let p = Params {
        m: u(m),
        n: u(n),
        k: u(k),
        has_bias: bias.is_some() as u32,
        a_i: u(a.1),
        a_k: u(a.2),
        b_k: u(b.1),
        b_j: u(b.2),
        groups_x: gx,
        _p: [0; 3],
    };
    let bb = bias.unwrap_or(b.0);
    ctx.launch(&MATMUL, &p, &[(1, a.0), (2, b.0), (3, bb), (4, &c)], [gx, m.div_ceil(16) as u32, gz]);
    c
}

/// x: `[n, i]`, weight: `[o, i]`, bias `[o]` → y = x·Wᵀ + b: `[n, o]`.
pub fn forward(
    ctx: &GpuContext,
    x: &GpuBuffer,
    w: &GpuBuffer,
    bias: Option<&GpuBuffer>,
    n: usize,
    i: usize,
    o: usize,
) -> GpuBuffer {
    matmul(ctx, (n, o, i), (x, i, 1), (w, 1, i), bias)
}

/// dy: `[n, o]`, weight: `[o, i]` → dx = dy·W: `[n, i]`.
pub fn grad_input(ctx: &GpuContext, dy: &GpuBuffer, w: &GpuBuffer, n: usize, i: usize, o: usize) -> GpuBuffer {
    matmul(ctx, (n, i, o), (dy, o, 1), (w, i, 1), None)
}

/// dy: `[n, o]`, x: `[n, i]` → dW = dyᵀ·x: `[o, i]`.
pub fn grad_weight(ctx: &GpuContext, dy: &GpuBuffer, x: &GpuBuffer, n: usize, i: usize, o: usize) -> GpuBuffer {
    matmul(ctx, (o, i, n), (dy, 1, o), (x, i, 1), None)
}
