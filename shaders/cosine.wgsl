// Cosine distances between sequence descriptors, in two steps over one tile:
//
// `dots`: frame-level dot products dots[i, j] = q[i]·r[j] for the tile's query
//   rows [rows_q, dim] and reference rows [rows_r, dim] (the output block plus a
//   halo of n − 1 earlier frames). Register-blocked: each thread owns 4 references
//   × 4 queries, so every loaded value feeds 4 FMAs and no barriers are needed.
// `seq_distance`: out[i, j] = 1 − Σ_k dots[f(t, k), f(s, k)] / (|Q_t|·|R_s|) for
//   t = q0 + i, s = r0 + j, f(t, k) = max(t − k, 0) (the sequence rule: missing
//   frames repeat the first one), with the sequences' squared norms given. A zero
//   norm gives distance 1 (cosine 0).

struct Params {
    rows_q: u32, rows_r: u32, dim: u32, n: u32,
    qa: u32, ra: u32, q0: u32, r0: u32,
    bq: u32, br: u32, groups_x: u32, _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> r: array<f32>;
@group(0) @binding(3) var<storage, read_write> dots_out: array<f32>;
@group(0) @binding(4) var<storage, read> dots_in: array<f32>;
@group(0) @binding(5) var<storage, read> qn2: array<f32>;
@group(0) @binding(6) var<storage, read> rn2: array<f32>;
@group(0) @binding(7) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(16, 4, 1)
fn dots(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j0 = (gid.x + gid.z * P.groups_x * 16u) * 4u;
    let i0 = gid.y * 4u;
    if (j0 >= P.rows_r || i0 >= P.rows_q) {
        return;
    }
    let jr = min(vec4<u32>(j0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.rows_r - 1u)) * P.dim;
    let iq = min(vec4<u32>(i0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.rows_q - 1u)) * P.dim;
    // a_i holds query i0 + i against references j0 .. j0 + 3
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var f = 0u; f < P.dim; f++) {
        let rv = vec4<f32>(r[jr.x + f], r[jr.y + f], r[jr.z + f], r[jr.w + f]);
        a0 += q[iq.x + f] * rv;
        a1 += q[iq.y + f] * rv;
        a2 += q[iq.z + f] * rv;
        a3 += q[iq.w + f] * rv;
    }
    store4(i0, j0, a0);
    store4(i0 + 1u, j0, a1);
    store4(i0 + 2u, j0, a2);
    store4(i0 + 3u, j0, a3);
}

fn store4(i: u32, j0: u32, v: vec4<f32>) {
    if (i >= P.rows_q) {
        return;
    }
    let base = i * P.rows_r;
    for (var c = 0u; c < 4u; c++) {
        if (j0 + c < P.rows_r) {
            dots_out[base + j0 + c] = v[c];
        }
    }
}

@compute @workgroup_size(64, 4, 1)
fn seq_distance(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x + gid.z * P.groups_x * 64u;
    let i = gid.y;
    if (j >= P.br || i >= P.bq) {
        return;
    }
    let t = P.q0 + i;
    let s = P.r0 + j;
    var acc = 0.0;
    for (var k = 0u; k < P.n; k++) {
        let ft = select(0u, t - k, t >= k) - P.qa;
        let fs = select(0u, s - k, s >= k) - P.ra;
        acc += dots_in[ft * P.rows_r + fs];
    }
    let denom = sqrt(qn2[i]) * sqrt(rn2[j]);
    out[i * P.br + j] = select(1.0, 1.0 - acc / denom, denom > 0.0);
}
