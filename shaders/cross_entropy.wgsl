// Row-wise softmax cross-entropy of logits x: [n, m] (InfoNCE's loss, and the
// multi-positive form of supervised contrastive learning).
//
// Row i's positives are cols[off[i] .. off[i + 1]] (column indices and offsets passed as
// f32, exact below 2^24; checked on the host: distinct, in range, never excluded). With
// exclude_self, column i takes no part in row i's softmax; with mask, neither does any
// entry whose keep flag is 0 (the host's excluded sets, row-major [n, m]). Row i's loss is
//   log Σ_j exp(x_ij − max_i) + mean_p (max_i − x_ip)
// over the included columns j: the max is subtracted before exp (no overflow for any
// finite logit) and max − x_p is formed before log Σ is added (large logits keep their
// precision). One workgroup of 64 threads per row, columns j ≡ lid (mod 64), sums by a
// tree in workgroup memory: deterministic. `forward` writes the rows' losses (0 for a row
// without positives); their mean is loss.wgsl's reduction. Rows are wid.x + wid.y·groups_x;
// a workgroup past the last row clamps to it and stores nothing (the barriers must be
// reached by the whole workgroup).

struct Params {
    n: u32, m: u32, exclude_self: u32, groups_x: u32,
    scale: f32, mask: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> off: array<f32>;
@group(0) @binding(3) var<storage, read> cols: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read> g: array<f32>;
@group(0) @binding(6) var<storage, read> keep: array<f32>;

const WG: u32 = 64u;
var<workgroup> red: array<vec2<f32>, 64>;

// op 0: sum, 1: max (of .x)
fn tree(lid: u32, v: vec2<f32>, op: u32) -> vec2<f32> {
    red[lid] = v;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half >>= 1u) {
        if (lid < half) {
            if (op == 1u) {
                red[lid] = max(red[lid], red[lid + half]);
            } else {
                red[lid] += red[lid + half];
            }
        }
        workgroupBarrier();
    }
    let total = red[0];
    // the next tree may overwrite red[0] only after every thread has read it
    workgroupBarrier();
    return total;
}

fn included(i: u32, j: u32) -> bool {
    return (P.exclude_self == 0u || i != j) && (P.mask == 0u || keep[i * P.m + j] != 0.0);
}

struct Stats {
    row: u32, base: u32, max: f32, p0: u32, np: u32,
}

// The row (clamped to the last), its max over the included columns and where its
// positives are.
fn stats(r: u32, lid: u32) -> Stats {
    var s: Stats;
    s.row = min(r, P.n - 1u);
    s.base = s.row * P.m;
    s.p0 = u32(off[s.row]);
    s.np = u32(off[s.row + 1u]) - s.p0;
    // the lowest finite f32
    var mx = bitcast<f32>(0xff7fffffu);
    for (var j = lid; j < P.m; j += WG) {
        if (included(s.row, j)) {
            mx = max(mx, x[s.base + j]);
        }
    }
    s.max = tree(lid, vec2<f32>(mx, 0.0), 1u).x;
    return s;
}

fn exp_sum(s: Stats, lid: u32) -> f32 {
    var e = 0.0;
    for (var j = lid; j < P.m; j += WG) {
        if (included(s.row, j)) {
            e += exp(x[s.base + j] - s.max);
        }
    }
    return e;
}

@compute @workgroup_size(64, 1, 1)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let r = wid.x + wid.y * P.groups_x;
    let s = stats(r, lid);
    var d = 0.0;
    for (var q = lid; q < s.np; q += WG) {
        d += s.max - x[s.base + u32(cols[s.p0 + q])];
    }
    let t = tree(lid, vec2<f32>(exp_sum(s, lid), d), 0u);
    if (r < P.n && lid == 0u) {
        out[s.row] = select(0.0, log(t.x) + t.y / f32(max(s.np, 1u)), s.np > 0u);
    }
}

// out = dx = g[0]·scale·(softmax_ij − [j ∈ P_i]/|P_i|) on included entries of rows with
// positives, 0 elsewhere; scale = 1/(rows with positives).
@compute @workgroup_size(64, 1, 1)
fn backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let r = wid.x + wid.y * P.groups_x;
    let s = stats(r, lid);
    let sum = tree(lid, vec2<f32>(exp_sum(s, lid), 0.0), 0u).x;
    if (r >= P.n) {
        return;
    }
    let k = g[0] * P.scale;
    for (var j = lid; j < P.m; j += WG) {
        out[s.base + j] = select(0.0, k * exp(x[s.base + j] - s.max) / sum, included(s.row, j) && s.np > 0u);
    }
    // the thread that wrote column c (c ≡ lid mod 64) subtracts its positive share, so no
    // other thread touches it and no barrier is needed
    let share = k / f32(max(s.np, 1u));
    for (var q = 0u; q < s.np; q++) {
        let c = u32(cols[s.p0 + q]);
        if (c % WG == lid) {
            out[s.base + c] -= share;
        }
    }
}
