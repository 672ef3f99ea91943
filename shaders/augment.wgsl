// Differentiable augmentation (DiffAugment) over x: [n, c, h, w].
//
// Per-sample parameters come in `prm` / `prm2` as f32 (the host clips shifts and
// boxes to the frame first, so the integers there are small and exact). Each
// backward is the same kernel: translation with the shift negated (flag 1), the
// same cutout mask, the colour ops without the brightness offset (flag 0).
// Per-sample means are trees in workgroup memory, one workgroup per sample, so
// results are deterministic.

struct Params {
    n: u32, c: u32, h: u32, w: u32,
    len: u32, groups_x: u32, flag: u32, _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<storage, read> prm: array<f32>;
@group(0) @binding(4) var<storage, read> prm2: array<f32>;
@group(0) @binding(5) var<storage, read_write> means: array<f32>;
@group(0) @binding(6) var<storage, read> means_in: array<f32>;

var<workgroup> red: array<f32, 256>;

fn flat(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * P.groups_x * 256u;
}

// y[n,c,i,j] = x[n,c,i−dy,j−dx] (0 outside); prm: [n, 2] as (dy, dx); flag 1 negates.
@compute @workgroup_size(256, 1, 1)
fn translate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat(gid);
    if (i >= P.len) {
        return;
    }
    let col = i % P.w;
    let row = (i / P.w) % P.h;
    let plane = i / (P.w * P.h);
    let n = plane / P.c;
    var dy = i32(prm[2u * n]);
    var dx = i32(prm[2u * n + 1u]);
    if (P.flag != 0u) {
        dy = -dy;
        dx = -dx;
    }
    let si = i32(row) - dy;
    let sj = i32(col) - dx;
    var v = 0.0;
    if (si >= 0 && si < i32(P.h) && sj >= 0 && sj < i32(P.w)) {
        v = x[(plane * P.h + u32(si)) * P.w + u32(sj)];
    }
    y[i] = v;
}

// y = x·mask, mask 0 inside the sample's clipped box; prm: [n, 4] as (y0, y1, x0, x1).
@compute @workgroup_size(256, 1, 1)
fn cutout(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat(gid);
    if (i >= P.len) {
        return;
    }
    let col = f32(i % P.w);
    let row = f32((i / P.w) % P.h);
    let n = i / (P.w * P.h * P.c);
    let b = 4u * n;
    let inside = row >= prm[b] && row < prm[b + 1u] && col >= prm[b + 2u] && col < prm[b + 3u];
    y[i] = select(x[i], 0.0, inside);
}

// means[s] = mean of sample s over (c, h, w); one workgroup per sample.
@compute @workgroup_size(256, 1, 1)
fn sample_mean(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let s = wid.x + wid.y * P.groups_x;
    let chw = P.c * P.h * P.w;
    var acc = 0.0;
    if (s < P.n) {
        for (var k = lid; k < chw; k += 256u) {
            acc += x[s * chw + k];
        }
    }
    red[lid] = acc;
    workgroupBarrier();
    for (var half = 128u; half > 0u; half >>= 1u) {
        if (lid < half) {
            red[lid] += red[lid + half];
        }
        workgroupBarrier();
    }
    if (lid == 0u && s < P.n) {
        means[s] = red[0] / f32(chw);
    }
}

// y = c_s·(x − m_s) + m_s + b_s; prm: contrast c [n], prm2: brightness b [n] (flag 1;
// flag 0 leaves it out: the backward), means_in: m [n].
@compute @workgroup_size(256, 1, 1)
fn brightness_contrast(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat(gid);
    if (i >= P.len) {
        return;
    }
    let s = i / (P.c * P.h * P.w);
    let m = means_in[s];
    var off = 0.0;
    if (P.flag != 0u) {
        off = prm2[s];
    }
    y[i] = prm[s] * (x[i] - m) + m + off;
}

// y = s_n·(x − μ) + μ, μ the mean over channels of each pixel; one thread per pixel
// (len = n·h·w); prm: s [n].
@compute @workgroup_size(256, 1, 1)
fn saturation(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = flat(gid);
    if (i >= P.len) {
        return;
    }
    let hw = P.h * P.w;
    let n = i / hw;
    let base = n * P.c * hw + i % hw;
    var sum = 0.0;
    for (var ch = 0u; ch < P.c; ch++) {
        sum += x[base + ch * hw];
    }
    let mu = sum / f32(P.c);
    let k = prm[n];
    for (var ch = 0u; ch < P.c; ch++) {
        y[base + ch * hw] = k * (x[base + ch * hw] - mu) + mu;
    }
}
