// Elementwise ops over flat arrays: add, tanh, sigmoid and their backward
// passes from the output, in-place accumulation, and broadcasting a scalar.
// `op` picks the function inside an entry point, so one pipeline serves a family.

struct Params {
    len: u32, groups_x: u32, op: u32, _pad: u32,
    alpha: f32, _p0: f32, _p1: f32, _p2: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

fn index(gid: vec3<u32>) -> u32 {
    return gid.x + gid.y * P.groups_x * 256u;
}

fn sigmoid(x: f32) -> f32 {
    // e^−|x| never overflows
    let e = exp(-abs(x));
    return select(e / (1.0 + e), 1.0 / (1.0 + e), x >= 0.0);
}

// op 0: tanh(a), 1: sigmoid(a), 2: alpha·a
@compute @workgroup_size(256, 1, 1)
fn unary(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= P.len) {
        return;
    }
    let x = a[i];
    var y = P.alpha * x;
    if (P.op == 0u) {
        y = tanh(x);
    } else if (P.op == 1u) {
        y = sigmoid(x);
    }
    out[i] = y;
}

// a = the forward output y, b = dy. op 0: tanh' = dy·(1 − y²); 1: sigmoid' = dy·y·(1 − y)
@compute @workgroup_size(256, 1, 1)
fn unary_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i >= P.len) {
        return;
    }
    let y = a[i];
    out[i] = select(b[i] * y * (1.0 - y), b[i] * (1.0 - y * y), P.op == 0u);
}

// out = a + alpha·b
@compute @workgroup_size(256, 1, 1)
fn add(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i < P.len) {
        out[i] = a[i] + P.alpha * b[i];
    }
}

// out += a
@compute @workgroup_size(256, 1, 1)
fn add_assign(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i < P.len) {
        out[i] += a[i];
    }
}

// out = alpha·a[0] everywhere (backward of a reduction to the scalar a)
@compute @workgroup_size(256, 1, 1)
fn broadcast(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = index(gid);
    if (i < P.len) {
        out[i] = P.alpha * a[0];
    }
}
