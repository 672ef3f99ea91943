// Leaky ReLU, elementwise over any shape: y = x if x > 0 else slope·x
// (ReLU is slope 0); the derivative at 0 is slope, as in PyTorch.

struct Params {
    len: u32, groups_x: u32, slope: f32, _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;
@group(0) @binding(3) var<storage, read> dy: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn forward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i < P.len) {
        let v = x[i];
        y[i] = select(P.slope * v, v, v > 0.0);
    }
}

// y here is dx.
@compute @workgroup_size(256, 1, 1)
fn backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i < P.len) {
        y[i] = select(P.slope * dy[i], dy[i], x[i] > 0.0);
    }
}
