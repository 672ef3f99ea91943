// Nearest-neighbour 2× upsampling of planes h × w (x: [n, c, h, w] → [n, c, 2h, 2w])
// and its gradient, the sum of each 2×2 block (in the CPU's order, so the bits agree).

struct Params {
    h: u32, w: u32, len: u32, groups_x: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> y: array<f32>;

// One thread per output (len = 4·|x|).
@compute @workgroup_size(256, 1, 1)
fn nearest2x(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.len) {
        return;
    }
    let ow = 2u * P.w;
    let col = i % ow;
    let r = i / ow;
    let row = r % (2u * P.h);
    let plane = r / (2u * P.h);
    y[i] = x[(plane * P.h + row / 2u) * P.w + col / 2u];
}

// One thread per input (len = |gx|); x here is the upstream gradient [n, c, 2h, 2w].
@compute @workgroup_size(256, 1, 1)
fn nearest2x_backward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * P.groups_x * 256u;
    if (i >= P.len) {
        return;
    }
    let ow = 2u * P.w;
    let col = i % P.w;
    let r = i / P.w;
    let row = r % P.h;
    let plane = r / P.h;
    let k = (plane * 2u * P.h + 2u * row) * ow + 2u * col;
    y[i] = x[k] + x[k + 1u] + x[k + ow] + x[k + ow + 1u];
}
