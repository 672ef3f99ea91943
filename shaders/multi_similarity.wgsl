// The multi-similarity loss (Wang et al. 2019) of similarities x: [n, m].
//
// role[i·m + j] says what entry (i, j) is to row i: 0 left out, 1 positive, 2 negative (the
// host's checked pairs). Row i's loss, over its kept entries, is
//   (1/α) log(1 + Σ_p e^{z_p}) + (1/β) log(1 + Σ_n e^{z_n}),
//   z_p = −α(x_ip − λ), z_n = β(x_in − λ);
// each term is computed as m + log(e^{−m} + Σ e^{z − m}) with m = max(0, max z): no
// exponent is positive, so any finite input is safe. With mining, a positive is kept if
// x_ip − ε < max_n x_in and a negative if x_in + ε > min_p x_ip, in f32 as the CPU does it;
// an empty set's max (min) is the lowest (highest) finite f32, so a row without negatives
// keeps no positive (ε ≤ 1, checked on the host). A row without positives has loss and
// gradient 0; scale = 1/(rows with positives). One workgroup of 64 threads per row,
// columns j ≡ lid (mod 64), reductions by a tree in workgroup memory: deterministic.
// `forward` writes the rows' losses; their mean is loss.wgsl's reduction. Rows are
// wid.x + wid.y·groups_x; a workgroup past the last row clamps to it and stores nothing.

struct Params {
    n: u32, m: u32, groups_x: u32, mining: u32,
    alpha: f32, beta: f32, base: f32, eps: f32,
    scale: f32, _p1: u32, _p2: u32, _p3: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> role: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read> g: array<f32>;

const WG: u32 = 64u;
const LOWEST: u32 = 0xff7fffffu;
var<workgroup> red: array<vec4<f32>, 64>;

// op 0: sum, 1: max
fn tree(lid: u32, v: vec4<f32>, op: u32) -> vec4<f32> {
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

struct Row {
    row: u32, base: u32, max_neg: f32, min_pos: f32,
    mp: f32, mn: f32, sp: f32, sn: f32, np: f32,
}

// 0: not kept, 1: a kept positive, 2: a kept negative.
fn kept(r: Row, j: u32) -> u32 {
    let c = role[r.base + j];
    let s = x[r.base + j];
    if (c == 1.0 && (P.mining == 0u || s - P.eps < r.max_neg)) {
        return 1u;
    }
    if (c == 2.0 && (P.mining == 0u || s + P.eps > r.min_pos)) {
        return 2u;
    }
    return 0u;
}

fn exponent(s: f32, k: u32) -> f32 {
    return select(P.beta * (s - P.base), -P.alpha * (s - P.base), k == 1u);
}

// The row (clamped to the last), its mining thresholds, and its two terms' max exponents
// and sums.
fn row_terms(rr: u32, lid: u32) -> Row {
    var r: Row;
    r.row = min(rr, P.n - 1u);
    r.base = r.row * P.m;
    let lowest = bitcast<f32>(LOWEST);
    var t = vec4<f32>(lowest, lowest, 0.0, 0.0);
    for (var j = lid; j < P.m; j += WG) {
        let c = role[r.base + j];
        let s = x[r.base + j];
        if (c == 2.0) {
            t.x = max(t.x, s);
        } else if (c == 1.0) {
            t.y = max(t.y, -s);
        }
    }
    t = tree(lid, t, 1u);
    r.max_neg = t.x;
    r.min_pos = -t.y;
    var mx = vec4<f32>(0.0);
    for (var j = lid; j < P.m; j += WG) {
        let k = kept(r, j);
        let z = exponent(x[r.base + j], k);
        if (k == 1u) {
            mx.x = max(mx.x, z);
        } else if (k == 2u) {
            mx.y = max(mx.y, z);
        }
    }
    mx = tree(lid, mx, 1u);
    r.mp = mx.x;
    r.mn = mx.y;
    var sum = vec4<f32>(0.0);
    for (var j = lid; j < P.m; j += WG) {
        let k = kept(r, j);
        let z = exponent(x[r.base + j], k);
        if (k == 1u) {
            sum.x += exp(z - r.mp);
        } else if (k == 2u) {
            sum.y += exp(z - r.mn);
        }
        sum.z += select(0.0, 1.0, role[r.base + j] == 1.0);
    }
    sum = tree(lid, sum, 0u);
    r.sp = sum.x;
    r.sn = sum.y;
    r.np = sum.z;
    return r;
}

@compute @workgroup_size(64, 1, 1)
fn forward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let rr = wid.x + wid.y * P.groups_x;
    let r = row_terms(rr, lid);
    if (rr < P.n && lid == 0u) {
        let lp = r.mp + log(exp(-r.mp) + r.sp);
        let ln = r.mn + log(exp(-r.mn) + r.sn);
        out[r.row] = select(0.0, lp / P.alpha + ln / P.beta, r.np > 0.0);
    }
}

// out = dx: −g[0]·scale·e^{z−m_p}/(e^{−m_p} + Σ_p) on kept positives, +g[0]·scale·e^{z−m_n}/
// (e^{−m_n} + Σ_n) on kept negatives, 0 elsewhere and on rows without positives.
@compute @workgroup_size(64, 1, 1)
fn backward(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let rr = wid.x + wid.y * P.groups_x;
    let r = row_terms(rr, lid);
    if (rr >= P.n) {
        return;
    }
    let k = select(0.0, g[0] * P.scale, r.np > 0.0);
    let dp = exp(-r.mp) + r.sp;
    let dn = exp(-r.mn) + r.sn;
    for (var j = lid; j < P.m; j += WG) {
        let kk = kept(r, j);
        let z = exponent(x[r.base + j], kk);
        var d = 0.0;
        if (kk == 1u) {
            d = -k * exp(z - r.mp) / dp;
        } else if (kk == 2u) {
            d = k * exp(z - r.mn) / dn;
        }
        out[r.base + j] = d;
    }
}
