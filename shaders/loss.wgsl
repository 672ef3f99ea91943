// Losses and reductions to a scalar, deterministic: each workgroup sums a fixed
// chunk in a fixed order and a tree; one workgroup then sums the partials in order.
// op 0: Σ a; 1: Σ (a − b)² (MSE); 2: Σ bce(a, b) with logits a and targets b;
// 3: Σ |a − b| (L1).

struct Params {
    len: u32, chunk: u32, op: u32, parts: u32,
    scale: f32, groups_x: u32, _p0: u32, _p1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> partial: array<f32>;
@group(0) @binding(4) var<storage, read> partial_in: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;
@group(0) @binding(6) var<storage, read> g: array<f32>;

var<workgroup> red: array<f32, 256>;

fn tree(lid: u32, v: f32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var half = 128u; half > 0u; half >>= 1u) {
        if (lid < half) {
            red[lid] += red[lid + half];
        }
        workgroupBarrier();
    }
    return red[0];
}

// Stable binary cross-entropy with logits: max(x, 0) − x·t + log(1 + e^−|x|).
fn bce(x: f32, t: f32) -> f32 {
    return max(x, 0.0) - x * t + log(1.0 + exp(-abs(x)));
}

fn term(i: u32) -> f32 {
    if (P.op == 1u) {
        let d = a[i] - b[i];
        return d * d;
    }
    if (P.op == 2u) {
        return bce(a[i], b[i]);
    }
    if (P.op == 3u) {
        return abs(a[i] - b[i]);
    }
    return a[i];
}

@compute @workgroup_size(256, 1, 1)
fn partial_sums(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let part = wid.x + wid.y * P.groups_x;
    let begin = part * P.chunk;
    let end = min(P.len, begin + P.chunk);
    var s = 0.0;
    for (var i = begin + lid; i < end; i += 256u) {
        s += term(i);
    }
    let total = tree(lid, s);
    if (lid == 0u && part < P.parts) {
        partial[part] = total;
    }
}

// out[0] = scale·Σ partial_in, in order (one workgroup).
@compute @workgroup_size(256, 1, 1)
fn final_sum(@builtin(local_invocation_index) lid: u32) {
    var s = 0.0;
    for (var i = lid; i < P.parts; i += 256u) {
        s += partial_in[i];
    }
    let total = tree(lid, s);
    if (lid == 0u) {
        out[0] = P.scale * total;
    }
}

// Gradient with respect to a, times the upstream scalar g[0] and `scale` (1/N):
// op 1: 2(a − b); op 2: σ(a) − b; op 3: sign(a − b), 0 where a = b.
@compute @workgroup_size(256, 1, 1)
fn backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.len) {
        return;
    }
    let k = g[0] * P.scale;
    if (P.op == 1u) {
        out[i] = k * 2.0 * (a[i] - b[i]);
    } else if (P.op == 3u) {
        out[i] = k * sign(a[i] - b[i]);
    } else {
        let e = exp(-abs(a[i]));
        let s = select(e / (1.0 + e), 1.0 / (1.0 + e), a[i] >= 0.0);
        out[i] = k * (s - b[i]);
    }
}
