// Dense GEMM on padded, reduction-major operands, for the conv GEMMs (after im2col.wgsl
// has laid them out):
//
//   C[m, n] = Σ_{r in this split's chunk} A[r, m] · B[r, n]   (+ bias[m])
//
// A is [r_total, mp] and B is [r_total, np] with mp, np multiples of 4 (the padding
// columns hold anything; they only reach outputs that are never stored), so each
// reduction step loads vec4s of A along m and of B along n with no bounds checks.
//
// Entry points (names give the outputs a thread owns, m × n; `Block` in src/gpu/gemm.rs
// picks one):
//   gemm_4x4    4×4 per thread, few registers: the default on real GPUs.
//   gemm_8x8    8×8 per thread: the middle size, never picked by default; tested and
//               benchmarked beside the others to show how the rate follows the tile.
//   gemm_16x16  16×16 per thread: the default on lavapipe (a CPU adapter).
//   gemm_wg64   64×64 per workgroup of 16×16 threads, 4×4 each, with the operands staged in
//               workgroup memory: for real GPUs, where workgroup tiling wins; not picked
//               by default until it has been measured on one.
// The first three use no workgroup memory and no barriers, which are costly on lavapipe.
//
// Tile size: a thread owning a×b outputs loads a + b values per reduction step for a·b
// FMAs. On lavapipe (Mesa 22.3) every storage-buffer load is a per-invocation scalar
// loop with a bounds check, so loads, not FMAs, set the rate and bigger tiles run faster.
// Measured at 1024³ on a shared 2-core AVX2 host (benches/gemm.rs, GFLOP/s): linear.wgsl's
// scalar-load 4×4 0.37, gemm_4x4 0.39, gemm_8x8 0.76, gemm_16x16 1.51; one column per
// invocation with rows shared by the workgroup (uniform loads) 0.17. A 32×16 tile gains
// little over 16×16 (1.31 against 1.21 in another run), not enough to pad m to 32.
//
// The epilogue stores C[m, n] for m < m_total, n < n_total at
//   split·out_split + m·out_m + (n / out_nd)·out_nq + n % out_nd,
// which is plain row-major [m_total, n_total] (out_nd ≥ n_total, out_m = n_total) or a
// conv output [batch, m_total, plane] with n = (image, pixel) (out_nd = plane,
// out_m = plane, out_nq = m_total·plane). Splits of the reduction (split-K) go to
// separate slices and are summed in order afterwards, so no float atomics.

struct Params {
    m_total: u32, n_total: u32, mp4: u32, np4: u32,
    r_total: u32, chunk: u32, has_bias: u32, groups_x: u32,
    out_m: u32, out_nd: u32, out_nq: u32, out_split: u32,
    z_tiles: u32, _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

// Where the 4 columns from n0 go in `c` (minus the row term), or NONE past n_total.
const NONE: u32 = 0xffffffffu;
fn col_offsets(n0: u32, split: u32) -> vec4<u32> {
    var o = vec4<u32>(NONE);
    for (var j = 0u; j < 4u; j++) {
        let n = n0 + j;
        if (n < P.n_total) {
            o[j] = split * P.out_split + (n / P.out_nd) * P.out_nq + n % P.out_nd;
        }
    }
    return o;
}

fn store_row(m: u32, o: vec4<u32>, v: vec4<f32>) {
    if (m >= P.m_total) {
        return;
    }
    var add = 0.0;
    if (P.has_bias != 0u) {
        add = bias[m];
    }
    let base = m * P.out_m;
    for (var j = 0u; j < 4u; j++) {
        if (o[j] != NONE) {
            c[base + o[j]] = v[j] + add;
        }
    }
}

// 4 rows (m) × 4 columns (n) per thread; x (+ z % z_tiles): column tiles,
// y: row tiles, z / z_tiles: the split. mp4 is a multiple of 1, np4 of 1.
@compute @workgroup_size(16, 4, 1)
fn gemm_4x4(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nt = (gid.x + (gid.z % P.z_tiles) * P.groups_x * 16u) * 1u;
    let split = gid.z / P.z_tiles;
    let mt = gid.y * 1u;
    if (nt >= P.np4 || mt >= P.mp4) {
        return;
    }
    let r0 = split * P.chunk;
    let r1 = min(P.r_total, r0 + P.chunk);
    var ia = r0 * P.mp4 + mt;
    var ib = r0 * P.np4 + nt;
    var c0_0 = vec4<f32>(0.0);
    var c1_0 = vec4<f32>(0.0);
    var c2_0 = vec4<f32>(0.0);
    var c3_0 = vec4<f32>(0.0);
    for (var r = r0; r < r1; r++) {
        let a0 = a[ia];
        let b0 = b[ib];
        c0_0 += a0.x * b0;
        c1_0 += a0.y * b0;
        c2_0 += a0.z * b0;
        c3_0 += a0.w * b0;
        ia += P.mp4;
        ib += P.np4;
    }
    let m0 = mt * 4u;
    let n0 = nt * 4u;
    let o0 = col_offsets(n0 + 0u, split);
    store_row(m0 + 0u, o0, c0_0);
    store_row(m0 + 1u, o0, c1_0);
    store_row(m0 + 2u, o0, c2_0);
    store_row(m0 + 3u, o0, c3_0);
}

// 8 rows (m) × 8 columns (n) per thread; x (+ z % z_tiles): column tiles,
// y: row tiles, z / z_tiles: the split. mp4 is a multiple of 2, np4 of 2.
@compute @workgroup_size(16, 4, 1)
fn gemm_8x8(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nt = (gid.x + (gid.z % P.z_tiles) * P.groups_x * 16u) * 2u;
    let split = gid.z / P.z_tiles;
    let mt = gid.y * 2u;
    if (nt >= P.np4 || mt >= P.mp4) {
        return;
    }
    let r0 = split * P.chunk;
    let r1 = min(P.r_total, r0 + P.chunk);
    var ia = r0 * P.mp4 + mt;
    var ib = r0 * P.np4 + nt;
    var c0_0 = vec4<f32>(0.0);
    var c0_1 = vec4<f32>(0.0);
    var c1_0 = vec4<f32>(0.0);
    var c1_1 = vec4<f32>(0.0);
    var c2_0 = vec4<f32>(0.0);
    var c2_1 = vec4<f32>(0.0);
    var c3_0 = vec4<f32>(0.0);
    var c3_1 = vec4<f32>(0.0);
    var c4_0 = vec4<f32>(0.0);
    var c4_1 = vec4<f32>(0.0);
    var c5_0 = vec4<f32>(0.0);
    var c5_1 = vec4<f32>(0.0);
    var c6_0 = vec4<f32>(0.0);
    var c6_1 = vec4<f32>(0.0);
    var c7_0 = vec4<f32>(0.0);
    var c7_1 = vec4<f32>(0.0);
    for (var r = r0; r < r1; r++) {
        let a0 = a[ia];
        let a1 = a[ia + 1u];
        let b0 = b[ib];
        let b1 = b[ib + 1u];
        c0_0 += a0.x * b0;
        c0_1 += a0.x * b1;
        c1_0 += a0.y * b0;
        c1_1 += a0.y * b1;
        c2_0 += a0.z * b0;
        c2_1 += a0.z * b1;
        c3_0 += a0.w * b0;
        c3_1 += a0.w * b1;
        c4_0 += a1.x * b0;
        c4_1 += a1.x * b1;
        c5_0 += a1.y * b0;
        c5_1 += a1.y * b1;
        c6_0 += a1.z * b0;
        c6_1 += a1.z * b1;
        c7_0 += a1.w * b0;
        c7_1 += a1.w * b1;
        ia += P.mp4;
        ib += P.np4;
    }
    let m0 = mt * 4u;
    let n0 = nt * 4u;
    let o0 = col_offsets(n0 + 0u, split);
    let o1 = col_offsets(n0 + 4u, split);
    store_row(m0 + 0u, o0, c0_0);
    store_row(m0 + 0u, o1, c0_1);
    store_row(m0 + 1u, o0, c1_0);
    store_row(m0 + 1u, o1, c1_1);
    store_row(m0 + 2u, o0, c2_0);
    store_row(m0 + 2u, o1, c2_1);
    store_row(m0 + 3u, o0, c3_0);
    store_row(m0 + 3u, o1, c3_1);
    store_row(m0 + 4u, o0, c4_0);
    store_row(m0 + 4u, o1, c4_1);
    store_row(m0 + 5u, o0, c5_0);
    store_row(m0 + 5u, o1, c5_1);
    store_row(m0 + 6u, o0, c6_0);
    store_row(m0 + 6u, o1, c6_1);
    store_row(m0 + 7u, o0, c7_0);
    store_row(m0 + 7u, o1, c7_1);
}

// 16 rows (m) × 16 columns (n) per thread; x (+ z % z_tiles): column tiles,
// y: row tiles, z / z_tiles: the split. mp4 is a multiple of 4, np4 of 4.
@compute @workgroup_size(16, 4, 1)
fn gemm_16x16(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nt = (gid.x + (gid.z % P.z_tiles) * P.groups_x * 16u) * 4u;
    let split = gid.z / P.z_tiles;
    let mt = gid.y * 4u;
    if (nt >= P.np4 || mt >= P.mp4) {
        return;
    }
    let r0 = split * P.chunk;
    let r1 = min(P.r_total, r0 + P.chunk);
    var ia = r0 * P.mp4 + mt;
    var ib = r0 * P.np4 + nt;
    var c0_0 = vec4<f32>(0.0);
    var c0_1 = vec4<f32>(0.0);
    var c0_2 = vec4<f32>(0.0);
    var c0_3 = vec4<f32>(0.0);
    var c1_0 = vec4<f32>(0.0);
    var c1_1 = vec4<f32>(0.0);
    var c1_2 = vec4<f32>(0.0);
    var c1_3 = vec4<f32>(0.0);
    var c2_0 = vec4<f32>(0.0);
    var c2_1 = vec4<f32>(0.0);
    var c2_2 = vec4<f32>(0.0);
    var c2_3 = vec4<f32>(0.0);
    var c3_0 = vec4<f32>(0.0);
    var c3_1 = vec4<f32>(0.0);
    var c3_2 = vec4<f32>(0.0);
    var c3_3 = vec4<f32>(0.0);
    var c4_0 = vec4<f32>(0.0);
    var c4_1 = vec4<f32>(0.0);
    var c4_2 = vec4<f32>(0.0);
    var c4_3 = vec4<f32>(0.0);
    var c5_0 = vec4<f32>(0.0);
    var c5_1 = vec4<f32>(0.0);
    var c5_2 = vec4<f32>(0.0);
    var c5_3 = vec4<f32>(0.0);
    var c6_0 = vec4<f32>(0.0);
    var c6_1 = vec4<f32>(0.0);
    var c6_2 = vec4<f32>(0.0);
    var c6_3 = vec4<f32>(0.0);
    var c7_0 = vec4<f32>(0.0);
    var c7_1 = vec4<f32>(0.0);
    var c7_2 = vec4<f32>(0.0);
    var c7_3 = vec4<f32>(0.0);
    var c8_0 = vec4<f32>(0.0);
    var c8_1 = vec4<f32>(0.0);
    var c8_2 = vec4<f32>(0.0);
    var c8_3 = vec4<f32>(0.0);
    var c9_0 = vec4<f32>(0.0);
    var c9_1 = vec4<f32>(0.0);
    var c9_2 = vec4<f32>(0.0);
    var c9_3 = vec4<f32>(0.0);
    var c10_0 = vec4<f32>(0.0);
    var c10_1 = vec4<f32>(0.0);
    var c10_2 = vec4<f32>(0.0);
    var c10_3 = vec4<f32>(0.0);
    var c11_0 = vec4<f32>(0.0);
    var c11_1 = vec4<f32>(0.0);
    var c11_2 = vec4<f32>(0.0);
    var c11_3 = vec4<f32>(0.0);
    var c12_0 = vec4<f32>(0.0);
    var c12_1 = vec4<f32>(0.0);
    var c12_2 = vec4<f32>(0.0);
    var c12_3 = vec4<f32>(0.0);
    var c13_0 = vec4<f32>(0.0);
    var c13_1 = vec4<f32>(0.0);
    var c13_2 = vec4<f32>(0.0);
    var c13_3 = vec4<f32>(0.0);
    var c14_0 = vec4<f32>(0.0);
    var c14_1 = vec4<f32>(0.0);
    var c14_2 = vec4<f32>(0.0);
    var c14_3 = vec4<f32>(0.0);
    var c15_0 = vec4<f32>(0.0);
    var c15_1 = vec4<f32>(0.0);
    var c15_2 = vec4<f32>(0.0);
    var c15_3 = vec4<f32>(0.0);
    for (var r = r0; r < r1; r++) {
        let a0 = a[ia];
        let a1 = a[ia + 1u];
        let a2 = a[ia + 2u];
        let a3 = a[ia + 3u];
        let b0 = b[ib];
        let b1 = b[ib + 1u];
        let b2 = b[ib + 2u];
        let b3 = b[ib + 3u];
        c0_0 += a0.x * b0;
        c0_1 += a0.x * b1;
        c0_2 += a0.x * b2;
        c0_3 += a0.x * b3;
        c1_0 += a0.y * b0;
        c1_1 += a0.y * b1;
        c1_2 += a0.y * b2;
        c1_3 += a0.y * b3;
        c2_0 += a0.z * b0;
        c2_1 += a0.z * b1;
        c2_2 += a0.z * b2;
        c2_3 += a0.z * b3;
        c3_0 += a0.w * b0;
        c3_1 += a0.w * b1;
        c3_2 += a0.w * b2;
        c3_3 += a0.w * b3;
        c4_0 += a1.x * b0;
        c4_1 += a1.x * b1;
        c4_2 += a1.x * b2;
        c4_3 += a1.x * b3;
        c5_0 += a1.y * b0;
        c5_1 += a1.y * b1;
        c5_2 += a1.y * b2;
        c5_3 += a1.y * b3;
        c6_0 += a1.z * b0;
        c6_1 += a1.z * b1;
        c6_2 += a1.z * b2;
        c6_3 += a1.z * b3;
        c7_0 += a1.w * b0;
        c7_1 += a1.w * b1;
        c7_2 += a1.w * b2;
        c7_3 += a1.w * b3;
        c8_0 += a2.x * b0;
        c8_1 += a2.x * b1;
        c8_2 += a2.x * b2;
        c8_3 += a2.x * b3;
        c9_0 += a2.y * b0;
        c9_1 += a2.y * b1;
        c9_2 += a2.y * b2;
        c9_3 += a2.y * b3;
        c10_0 += a2.z * b0;
        c10_1 += a2.z * b1;
        c10_2 += a2.z * b2;
        c10_3 += a2.z * b3;
        c11_0 += a2.w * b0;
        c11_1 += a2.w * b1;
        c11_2 += a2.w * b2;
        c11_3 += a2.w * b3;
        c12_0 += a3.x * b0;
        c12_1 += a3.x * b1;
        c12_2 += a3.x * b2;
        c12_3 += a3.x * b3;
        c13_0 += a3.y * b0;
        c13_1 += a3.y * b1;
        c13_2 += a3.y * b2;
        c13_3 += a3.y * b3;
        c14_0 += a3.z * b0;
        c14_1 += a3.z * b1;
        c14_2 += a3.z * b2;
        c14_3 += a3.z * b3;
        c15_0 += a3.w * b0;
        c15_1 += a3.w * b1;
        c15_2 += a3.w * b2;
        c15_3 += a3.w * b3;
        ia += P.mp4;
        ib += P.np4;
    }
    let m0 = mt * 4u;
    let n0 = nt * 4u;
    let o0 = col_offsets(n0 + 0u, split);
    let o1 = col_offsets(n0 + 4u, split);
    let o2 = col_offsets(n0 + 8u, split);
    let o3 = col_offsets(n0 + 12u, split);
    store_row(m0 + 0u, o0, c0_0);
    store_row(m0 + 0u, o1, c0_1);
    store_row(m0 + 0u, o2, c0_2);
    store_row(m0 + 0u, o3, c0_3);
    store_row(m0 + 1u, o0, c1_0);
    store_row(m0 + 1u, o1, c1_1);
    store_row(m0 + 1u, o2, c1_2);
    store_row(m0 + 1u, o3, c1_3);
    store_row(m0 + 2u, o0, c2_0);
    store_row(m0 + 2u, o1, c2_1);
    store_row(m0 + 2u, o2, c2_2);
    store_row(m0 + 2u, o3, c2_3);
    store_row(m0 + 3u, o0, c3_0);
    store_row(m0 + 3u, o1, c3_1);
    store_row(m0 + 3u, o2, c3_2);
    store_row(m0 + 3u, o3, c3_3);
    store_row(m0 + 4u, o0, c4_0);
    store_row(m0 + 4u, o1, c4_1);
    store_row(m0 + 4u, o2, c4_2);
    store_row(m0 + 4u, o3, c4_3);
    store_row(m0 + 5u, o0, c5_0);
    store_row(m0 + 5u, o1, c5_1);
    store_row(m0 + 5u, o2, c5_2);
    store_row(m0 + 5u, o3, c5_3);
    store_row(m0 + 6u, o0, c6_0);
    store_row(m0 + 6u, o1, c6_1);
    store_row(m0 + 6u, o2, c6_2);
    store_row(m0 + 6u, o3, c6_3);
    store_row(m0 + 7u, o0, c7_0);
    store_row(m0 + 7u, o1, c7_1);
    store_row(m0 + 7u, o2, c7_2);
    store_row(m0 + 7u, o3, c7_3);
    store_row(m0 + 8u, o0, c8_0);
    store_row(m0 + 8u, o1, c8_1);
    store_row(m0 + 8u, o2, c8_2);
    store_row(m0 + 8u, o3, c8_3);
    store_row(m0 + 9u, o0, c9_0);
    store_row(m0 + 9u, o1, c9_1);
    store_row(m0 + 9u, o2, c9_2);
    store_row(m0 + 9u, o3, c9_3);
    store_row(m0 + 10u, o0, c10_0);
    store_row(m0 + 10u, o1, c10_1);
    store_row(m0 + 10u, o2, c10_2);
    store_row(m0 + 10u, o3, c10_3);
    store_row(m0 + 11u, o0, c11_0);
    store_row(m0 + 11u, o1, c11_1);
    store_row(m0 + 11u, o2, c11_2);
    store_row(m0 + 11u, o3, c11_3);
    store_row(m0 + 12u, o0, c12_0);
    store_row(m0 + 12u, o1, c12_1);
    store_row(m0 + 12u, o2, c12_2);
    store_row(m0 + 12u, o3, c12_3);
    store_row(m0 + 13u, o0, c13_0);
    store_row(m0 + 13u, o1, c13_1);
    store_row(m0 + 13u, o2, c13_2);
    store_row(m0 + 13u, o3, c13_3);
    store_row(m0 + 14u, o0, c14_0);
    store_row(m0 + 14u, o1, c14_1);
    store_row(m0 + 14u, o2, c14_2);
    store_row(m0 + 14u, o3, c14_3);
    store_row(m0 + 15u, o0, c15_0);
    store_row(m0 + 15u, o1, c15_1);
    store_row(m0 + 15u, o2, c15_2);
    store_row(m0 + 15u, o3, c15_3);
}


// Workgroup-tiled: 16×16 threads share a 64 (m) × 64 (n) output tile, 4×4 per thread.
// Each 16-deep step of the reduction stages A's [16, 64] and B's [16, 64] slices in
// workgroup memory (one vec4 of each per thread), then every thread reads its 4 rows and
// 4 columns from there: 2 global loads per thread per 16 steps instead of 32 for gemm_4x4.
// For real GPUs (on lavapipe barriers are costly, see the header); `Block::for_adapter`
// picks it only once it has been measured there. x (+ z % z_tiles): column tiles of the
// workgroup, y: row tiles, z / z_tiles: the split. mp4 and np4 are multiples of 1.
var<workgroup> wa: array<vec4<f32>, 256>;
var<workgroup> wb: array<vec4<f32>, 256>;

@compute @workgroup_size(16, 16, 1)
fn gemm_wg64(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let split = wid.z / P.z_tiles;
    let n4 = (wid.x + (wid.z % P.z_tiles) * P.groups_x) * 16u + lid.x;
    let m4 = wid.y * 16u + lid.y;
    // the columns and rows this thread stages (the same vec4 index along the tile)
    let n4_load = n4;
    let m4_load = wid.y * 16u + lid.x;
    let r0 = split * P.chunk;
    let r1 = min(P.r_total, r0 + P.chunk);
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    for (var rk = r0; rk < r1; rk += 16u) {
        // thread (x, y) stages row rk + y: A's vec4 x of the tile, B's vec4 x of the tile
        let r = rk + lid.y;
        var av = vec4<f32>(0.0);
        var bv = vec4<f32>(0.0);
        if (r < r1 && m4_load < P.mp4) {
            av = a[r * P.mp4 + m4_load];
        }
        if (r < r1 && n4_load < P.np4) {
            bv = b[r * P.np4 + n4_load];
        }
        wa[lid.y * 16u + lid.x] = av;
        wb[lid.y * 16u + lid.x] = bv;
        workgroupBarrier();
        for (var k = 0u; k < 16u; k++) {
            let x = wa[k * 16u + lid.y];
            let y = wb[k * 16u + lid.x];
            c0 += x.x * y;
            c1 += x.y * y;
            c2 += x.z * y;
            c3 += x.w * y;
        }
        workgroupBarrier();
    }
    if (n4 >= P.np4 || m4 >= P.mp4) {
        return;
    }
    let m0 = m4 * 4u;
    let o = col_offsets(n4 * 4u, split);
    store_row(m0 + 0u, o, c0);
    store_row(m0 + 1u, o, c1);
    store_row(m0 + 2u, o, c2);
    store_row(m0 + 3u, o, c3);
}
