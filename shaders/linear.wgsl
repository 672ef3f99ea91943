// Strided GEMM for the fully connected layer: C[i, j] = Σ_k A(i, k)·B(k, j) (+ bias[j]),
// with A(i, k) = a[i·a_i + k·a_k] and B(k, j) = b[k·b_k + j·b_j], so one kernel serves
// y = x·Wᵀ, dx = dy·W and dW = dyᵀ·x. Register-blocked: each thread owns 4×4 of C,
// its row and column state in vec4 lanes, no workgroup memory.

struct Params {
    m: u32, n: u32, k: u32, has_bias: u32,
    a_i: u32, a_k: u32, b_k: u32, b_j: u32,
    groups_x: u32, _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> c: array<f32>;

// x: column tiles of 4 (j), y: row tiles of 4 (i), z: more column tiles
@compute @workgroup_size(16, 4, 1)
fn matmul(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j0 = (gid.x + gid.z * P.groups_x * 16u) * 4u;
    let i0 = gid.y * 4u;
    if (i0 >= P.m || j0 >= P.n) {
        return;
    }
    let lane = vec4<u32>(0u, 1u, 2u, 3u);
    let rows = min(vec4<u32>(i0) + lane, vec4<u32>(P.m - 1u)) * P.a_i;
    let cols = min(vec4<u32>(j0) + lane, vec4<u32>(P.n - 1u)) * P.b_j;
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);
    for (var k = 0u; k < P.k; k++) {
        let ak = rows + k * P.a_k;
        let bk = cols + k * P.b_k;
        let av = vec4<f32>(a[ak.x], a[ak.y], a[ak.z], a[ak.w]);
        let bv = vec4<f32>(b[bk.x], b[bk.y], b[bk.z], b[bk.w]);
        c0 += av.x * bv;
        c1 += av.y * bv;
        c2 += av.z * bv;
        c3 += av.w * bv;
    }
    var bb = vec4<f32>(0.0);
    if (P.has_bias != 0u) {
        let jb = min(vec4<u32>(j0) + lane, vec4<u32>(P.n - 1u));
        bb = vec4<f32>(bias[jb.x], bias[jb.y], bias[jb.z], bias[jb.w]);
    }
    let acc = array<vec4<f32>, 4>(c0 + bb, c1 + bb, c2 + bb, c3 + bb);
    for (var r = 0u; r < 4u; r++) {
        if (i0 + r >= P.m) {
            break;
        }
        for (var q = 0u; q < 4u; q++) {
            if (j0 + q < P.n) {
                c[(i0 + r) * P.n + j0 + q] = acc[r][q];
            }
        }
    }
}
