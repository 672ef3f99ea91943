// Deterministic reductions: fixed-order per-thread sums, then a tree in workgroup
// memory. No float atomics, so every run gives the same bits.

struct Params {
    n: u32, c: u32, plane: u32, len: u32,
    splits: u32, groups_x: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

var<workgroup> red: array<f32, 256>;

// out[ch] = Σ_{i, j} x[i, ch, j] for x: [n, c, plane]; one workgroup per channel.
@compute @workgroup_size(256, 1, 1)
fn channel_sum(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let ch = wid.x + wid.y * P.groups_x;
    let count = P.n * P.plane;
    var s = 0.0;
    if (ch < P.c) {
        for (var i = lid; i < count; i += 256u) {
            s += x[((i / P.plane) * P.c + ch) * P.plane + i % P.plane];
        }
    }
    red[lid] = s;
    workgroupBarrier();
    for (var half = 128u; half > 0u; half >>= 1u) {
        if (lid < half) {
            red[lid] += red[lid + half];
        }
        workgroupBarrier();
    }
    if (lid == 0u && ch < P.c) {
        out[ch] = red[0];
    }
}

// out[i] = Σ_s x[s·len + i], summed in split order (split-K partials).
@compute @workgroup_size(256, 1, 1)
fn sum_splits(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.len) {
        return;
    }
    var s = 0.0;
    for (var k = 0u; k < P.splits; k++) {
        s += x[k * P.len + i];
    }
    out[i] = s;
}
