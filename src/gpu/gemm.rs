//! Launcher for gemm.wgsl: `C[m, n] = Σ_r A[r, m]·B[r, n] (+ bias[m])` on padded,
//! reduction-major operands, with a strided epilogue and optional split-K.

use super::context::{split_groups, GpuBuffer, GpuContext, Kernel, MAX_GROUPS};
use bytemuck::{Pod, Zeroable};

const SRC: &str = include_str!("../../shaders/gemm.wgsl");
/// 4×4 outputs per thread.
pub const GEMM_4X4: Kernel = Kernel { file: "gemm.wgsl", source: SRC, entry: "gemm_4x4" };
/// 8×8 outputs per thread.
pub const GEMM_8X8: Kernel = Kernel { file: "gemm.wgsl", source: SRC, entry: "gemm_8x8" };
/// 16×16 outputs per thread.
pub const GEMM_16X16: Kernel = Kernel { file: "gemm.wgsl", source: SRC, entry: "gemm_16x16" };
/// Workgroup-tiled: 64×64 outputs per workgroup of 16×16 threads (4×4 each), operands staged
/// in workgroup memory.
pub const GEMM_WG64: Kernel = Kernel { file: "gemm.wgsl", source: SRC, entry: "gemm_wg64" };

/// Mirrors `Params` in gemm.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    m_total: u32,
    n_total: u32,
    mp4: u32,
    np4: u32,
    r_total: u32,
    chunk: u32,
    has_bias: u32,
    groups_x: u32,
    out_m: u32,
    out_nd: u32,
    out_nq: u32,
    out_split: u32,
    z_tiles: u32,
    _p: [u32; 3],
}

/// Outputs per thread, m × n (gemm.wgsl's header has the measured rates); `Wg64`: 4 × 4 per
/// thread in 64 × 64 workgroup tiles staged in workgroup memory (for real GPUs; not yet
/// measured on one, so [`Block::for_adapter`] does not pick it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Block {
    B4x4,
    B8x8,
    B16x16,
    Wg64,
}

impl Block {
    /// Every variant (the tests run them all).
    pub const ALL: [Block; 4] = [Block::B4x4, Block::B8x8, Block::B16x16, Block::Wg64];

    /// The variant for an adapter: lavapipe (a CPU adapter, where loads dominate) the
    /// biggest tile, a real GPU the 4×4 one.
    pub fn for_adapter(ctx: &GpuContext) -> Block {
        if ctx.info.device_type == wgpu::DeviceType::Cpu {
            Block::B16x16
        } else {
            Block::B4x4
        }
    }

    /// The multiple A's padded width `mp` must have (rows of m per thread).
    pub fn m_align(self) -> usize {
        match self {
            Block::B4x4 | Block::Wg64 => 4,
            Block::B8x8 => 8,
            Block::B16x16 => 16,
        }
    }
    /// The multiple B's padded width `np` must have (columns of n per thread).
    pub fn n_align(self) -> usize {
        match self {
            Block::B4x4 | Block::Wg64 => 4,
            Block::B8x8 => 8,
            Block::B16x16 => 16,
        }
    }
    fn kernel(self) -> &'static Kernel {
        match self {
            Block::B4x4 => &GEMM_4X4,
            Block::B8x8 => &GEMM_8X8,
            Block::B16x16 => &GEMM_16X16,
            Block::Wg64 => &GEMM_WG64,
        }
    }
    /// Threads a workgroup spans along m (its `workgroup_size` y): 16 for the workgroup tile.
    fn wg_rows(self) -> usize {
        match self {
            Block::Wg64 => 16,
            _ => 4,
        }
    }
}

/// Where `C[m, n]` goes: `split·split_stride + m·m_stride + (n / n_div)·n_q_stride + n % n_div`.
#[derive(Clone, Copy, Debug)]
pub struct OutMap {
    pub m_stride: usize,
    pub n_div: usize,
    pub n_q_stride: usize,
    pub split_stride: usize,
}

impl OutMap {
    /// Row-major `[m, n]`, one slice of `m·n` per split.
    pub fn row_major(m: usize, n: usize) -> Self {
        OutMap { m_stride: n, n_div: n.max(1), n_q_stride: 0, split_stride: m * n }
    }
}

/// The GEMM's shape: `m × n`, reduction `r`; `mp`, `np` are the padded widths of A and B.
#[derive(Clone, Copy, Debug)]
pub struct Dims {
    pub m: usize,
    pub n: usize,
    pub r: usize,
    pub mp: usize,
    pub np: usize,
}

/// Records `out[map(split, m, n)] = Σ_{r in split} A[r, m]·B[r, n] (+ bias[m])` for
/// A: `[r, mp]`, B: `[r, np]` (`mp` a multiple of `block.m_align()`, `np` of `block.n_align()`),
/// the reduction cut into `splits` chunks of `chunk` (`splits·chunk ≥ r`).
#[allow(clippy::too_many_arguments)]
pub fn gemm_into(
    ctx: &GpuContext,
    block: Block,
    d: Dims,
    a: &GpuBuffer,
    b: &GpuBuffer,
    bias: Option<&GpuBuffer>,
    map: OutMap,
    (splits, chunk): (usize, usize),
    out: &GpuBuffer,
) {
    assert!(d.mp.is_multiple_of(block.m_align()) && d.np.is_multiple_of(block.n_align()));
    assert!(d.mp >= d.m && d.np >= d.n);
    assert!(a.len() >= d.r * d.mp && b.len() >= d.r * d.np && splits * chunk >= d.r);
    let (np4, mp4) = (d.np / 4, d.mp / 4);
    let (gx, zt) = split_groups((d.np / block.n_align()).div_ceil(16));
    let gy = (d.mp / block.m_align()).div_ceil(block.wg_rows());
    assert!(gy <= MAX_GROUPS as usize && splits * zt as usize <= MAX_GROUPS as usize);
    let u = |v: usize| v as u32;
    let p = Params {
        m_total: u(d.m),
        n_total: u(d.n),
        mp4: u(mp4),
        np4: u(np4),
        r_total: u(d.r),
        chunk: u(chunk),
        has_bias: bias.is_some() as u32,
        groups_x: gx,
        out_m: u(map.m_stride),
        out_nd: u(map.n_div),
        out_nq: u(map.n_q_stride),
        out_split: u(map.split_stride),
        z_tiles: zt,
        _p: [0; 3],
    };
    let bb = bias.unwrap_or(a);
    ctx.launch(block.kernel(), &p, &[(1, a), (2, b), (3, bb), (4, out)], [gx, gy as u32, zt * splits as u32]);
}

/// Row-major `C[m, n] = Σ_r A[r, m]·B[r, n]` (no split) into a new buffer.
pub fn gemm(ctx: &GpuContext, block: Block, d: Dims, a: &GpuBuffer, b: &GpuBuffer) -> GpuBuffer {
    let out = ctx.alloc(d.m * d.n);
    gemm_into(ctx, block, d, a, b, None, OutMap::row_major(d.m, d.n), (1, d.r.max(1)), &out);
    out
}
