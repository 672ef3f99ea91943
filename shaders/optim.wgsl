// Optimizer updates, in place: Adam (PyTorch semantics, bias-corrected, L2 weight
// decay added to the gradient) and plain SGD.

struct Params {
    len: u32, groups_x: u32, _p0: u32, _p1: u32,
    lr: f32, beta1: f32, beta2: f32, eps: f32,
    weight_decay: f32, bias1: f32, bias2: f32, _p2: f32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read_write> w: array<f32>;
@group(0) @binding(2) var<storage, read> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> m: array<f32>;
@group(0) @binding(4) var<storage, read_write> v: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn adam(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.len) {
        return;
    }
    let g = grad[i] + P.weight_decay * w[i];
    let mi = P.beta1 * m[i] + (1.0 - P.beta1) * g;
    let vi = P.beta2 * v[i] + (1.0 - P.beta2) * g * g;
    m[i] = mi;
    v[i] = vi;
    w[i] = w[i] - P.lr * (mi / P.bias1) / (sqrt(vi / P.bias2) + P.eps);
}

@compute @workgroup_size(256, 1, 1)
fn sgd(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i < P.len) {
        w[i] = w[i] - P.lr * (grad[i] + P.weight_decay * w[i]);
    }
}
