// Batch normalisation over x: [n, c, hw] (PyTorch BatchNorm2d semantics).
//
// `saved` holds per channel (mean, invstd) as [2·c]. Statistics are two-pass
// (mean first, then squared deviations from it) because E[x²] − E[x]² cancels
// catastrophically when the mean is large; reductions are trees in workgroup
// memory, one workgroup per channel, so results are deterministic.

struct Params {
    n: u32, c: u32, hw: u32, train: u32,
    eps: f32, momentum: f32, groups_x: u32, _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> running_mean: array<f32>;
@group(0) @binding(3) var<storage, read_write> running_var: array<f32>;
@group(0) @binding(4) var<storage, read_write> saved: array<f32>;
@group(0) @binding(5) var<storage, read> saved_in: array<f32>;
@group(0) @binding(6) var<storage, read> gamma: array<f32>;
@group(0) @binding(7) var<storage, read> beta: array<f32>;
@group(0) @binding(8) var<storage, read_write> y: array<f32>;
@group(0) @binding(9) var<storage, read> dy: array<f32>;
@group(0) @binding(10) var<storage, read_write> dgamma: array<f32>;
@group(0) @binding(11) var<storage, read_write> dbeta: array<f32>;
@group(0) @binding(12) var<storage, read> dgamma_in: array<f32>;
@group(0) @binding(13) var<storage, read> dbeta_in: array<f32>;

var<workgroup> red: array<vec2<f32>, 256>;

fn tree(lid: u32, v: vec2<f32>) -> vec2<f32> {
    red[lid] = v;
    workgroupBarrier();
    for (var half = 128u; half > 0u; half >>= 1u) {
        if (lid < half) {
            red[lid] += red[lid + half];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

fn at(i: u32, ch: u32) -> u32 {
    return ((i / P.hw) * P.c + ch) * P.hw + i % P.hw;
}

// saved = (mean, invstd) per channel; in training mode also updates the running statistics.
@compute @workgroup_size(256, 1, 1)
fn stats(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let ch = min(wid.x + wid.y * P.groups_x, P.c - 1u);
    let count = P.n * P.hw;
    var mean = running_mean[ch];
    var v = running_var[ch];
    if (P.train != 0u) {
        var s = 0.0;
        for (var i = lid; i < count; i += 256u) {
            s += x[at(i, ch)];
        }
        mean = tree(lid, vec2<f32>(s, 0.0)).x / f32(count);
        var q = 0.0;
        for (var i = lid; i < count; i += 256u) {
            let d = x[at(i, ch)] - mean;
            q += d * d;
        }
        v = tree(lid, vec2<f32>(q, 0.0)).x / f32(count);
    }
    if (lid == 0u && wid.x + wid.y * P.groups_x < P.c) {
        saved[2u * ch] = mean;
        saved[2u * ch + 1u] = 1.0 / sqrt(v + P.eps);
        if (P.train != 0u) {
            let m = P.momentum;
            running_mean[ch] = (1.0 - m) * running_mean[ch] + m * mean;
            running_var[ch] = (1.0 - m) * running_var[ch] + m * v * f32(count) / f32(count - 1u);
        }
    }
}

// y = (x − mean)·invstd·γ + β, elementwise.
@compute @workgroup_size(256, 1, 1)
fn apply(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.n * P.c * P.hw) {
        return;
    }
    let ch = (i / P.hw) % P.c;
    y[i] = (x[i] - saved_in[2u * ch]) * saved_in[2u * ch + 1u] * gamma[ch] + beta[ch];
}

// dγ = Σ dy·x̂ and dβ = Σ dy per channel.
@compute @workgroup_size(256, 1, 1)
fn backward_reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let ch = min(wid.x + wid.y * P.groups_x, P.c - 1u);
    let count = P.n * P.hw;
    let mean = saved_in[2u * ch];
    let inv = saved_in[2u * ch + 1u];
    var acc = vec2<f32>(0.0, 0.0);
    for (var i = lid; i < count; i += 256u) {
        let k = at(i, ch);
        acc += vec2<f32>(dy[k] * (x[k] - mean) * inv, dy[k]);
    }
    let r = tree(lid, acc);
    if (lid == 0u && wid.x + wid.y * P.groups_x < P.c) {
        dgamma[ch] = r.x;
        dbeta[ch] = r.y;
    }
}

// dx = γ·invstd·(dy − dβ/M − x̂·dγ/M) in training mode, γ·invstd·dy in eval mode.
@compute @workgroup_size(256, 1, 1)
fn backward_data(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.n * P.c * P.hw) {
        return;
    }
    let ch = (i / P.hw) % P.c;
    let inv = saved_in[2u * ch + 1u];
    var g = dy[i];
    if (P.train != 0u) {
        let m = f32(P.n * P.hw);
        let xh = (x[i] - saved_in[2u * ch]) * inv;
        g = g - dbeta_in[ch] / m - xh * dgamma_in[ch] / m;
    }
    y[i] = gamma[ch] * inv * g;
}
