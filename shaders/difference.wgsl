// SeqSLAM's difference matrix for one tile: out[i, j] = mean_f |q[i, f] − r[j, f]|
// for query rows q: [bq, dim] and reference rows r: [br, dim]; out: [bq, br]
// (query-major, so each query's column along the reference axis is contiguous).
// Register-blocked like cosine.wgsl: each thread owns 4 references × 4 queries.

struct Params {
    bq: u32, br: u32, dim: u32, groups_x: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> q: array<f32>;
@group(0) @binding(2) var<storage, read> r: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(16, 4, 1)
fn mean_abs_diff(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j0 = (gid.x + gid.z * P.groups_x * 16u) * 4u;
    let i0 = gid.y * 4u;
    if (j0 >= P.br || i0 >= P.bq) {
        return;
    }
    let jr = min(vec4<u32>(j0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.br - 1u)) * P.dim;
    let iq = min(vec4<u32>(i0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.bq - 1u)) * P.dim;
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var f = 0u; f < P.dim; f++) {
        let rv = vec4<f32>(r[jr.x + f], r[jr.y + f], r[jr.z + f], r[jr.w + f]);
        a0 += abs(vec4<f32>(q[iq.x + f]) - rv);
        a1 += abs(vec4<f32>(q[iq.y + f]) - rv);
        a2 += abs(vec4<f32>(q[iq.z + f]) - rv);
        a3 += abs(vec4<f32>(q[iq.w + f]) - rv);
    }
    let inv = 1.0 / f32(P.dim);
    store4(i0, j0, a0 * inv);
    store4(i0 + 1u, j0, a1 * inv);
    store4(i0 + 2u, j0, a2 * inv);
    store4(i0 + 3u, j0, a3 * inv);
}

fn store4(i: u32, j0: u32, v: vec4<f32>) {
    if (i >= P.bq) {
        return;
    }
    for (var c = 0u; c < 4u; c++) {
        if (j0 + c < P.br) {
            out[i * P.br + j0 + c] = v[c];
        }
    }
}
