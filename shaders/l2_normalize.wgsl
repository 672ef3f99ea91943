// Row-wise L2 normalisation of x: [n, d] (PyTorch's F.normalize): y = x / max(‖x‖, eps).
//
// One workgroup of 64 threads per row: each thread sums its columns j ≡ lid (mod 64) in
// order, a tree in workgroup memory adds the threads' sums, so results are deterministic
// and d need not be a multiple of 64. A zero row stays 0 (eps > 0, checked on the host).
// Rows are wid.x + wid.y·groups_x; a workgroup past the last row clamps to it and stores
// nothing (no early return: the barriers must be reached by the whole workgroup).

struct Params {
    n: u32, d: u32, eps: f32, groups_x: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<storage, read> g: array<f32>;

const WG: u32 = 64u;
var<workgroup> red: array<vec2<f32>, 64>;

fn tree(lid: u32, v: vec2<f32>) -> vec2<f32> {
    red[lid] = v;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half >>= 1u) {
        if (lid < half) {
            red[lid] += red[lid + half];
        }
        workgroupBarrier();
    }
    let total = red[0];
    // the next tree may overwrite red[0] only after every thread has read it
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64, 1, 1)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let r = wid.x + wid.y * P.groups_x;
    let base = min(r, P.n - 1u) * P.d;
    var s = 0.0;
    for (var j = lid; j < P.d; j += WG) {
        let v = x[base + j];
        s += v * v;
    }
    let inv = 1.0 / max(sqrt(tree(lid, vec2<f32>(s, 0.0)).x), P.eps);
    if (r < P.n) {
        for (var j = lid; j < P.d; j += WG) {
            out[base + j] = x[base + j] * inv;
        }
    }
}

// out = dx: with nrm = ‖x‖, (g − x·(g·x)/nrm²)/nrm where nrm ≥ eps (the gradient of
// clamp_min passes at the bound, as PyTorch's), else g/eps.
@compute @workgroup_size(64, 1, 1)
fn backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let r = wid.x + wid.y * P.groups_x;
    let base = min(r, P.n - 1u) * P.d;
    var s = vec2<f32>(0.0);
    for (var j = lid; j < P.d; j += WG) {
        let v = x[base + j];
        s += vec2<f32>(v * v, v * g[base + j]);
    }
    let t = tree(lid, s);
    let nrm = sqrt(t.x);
    if (r < P.n) {
        if (nrm >= P.eps) {
            let inv = 1.0 / nrm;
            let k = t.y * inv * inv;
            for (var j = lid; j < P.d; j += WG) {
                out[base + j] = (g[base + j] - x[base + j] * k) * inv;
            }
        } else {
            for (var j = lid; j < P.d; j += WG) {
                out[base + j] = g[base + j] / P.eps;
            }
        }
    }
}
