// The stride-skipping gather: conv_transpose2d forward, and conv2d's input gradient.
//
// dst[n, ci, y, x] = Σ_{co, ky, kx} src[n, co, oy, ox] · weight[co, ci, ky, kx] (+ bias[ci])
// over the taps with y = oy·s − p + ky and x = ox·s − p + kx, i.e. only the ky, kx with
// (y + p − ky) % s == 0 are visited. Geometry as conv2d.wgsl: dst is the image side
// [n, c_in, h, w], src the out side [n, c_out, ho, wo], weight [c_out, c_in, kh, kw].
//
// Each thread owns 4 output columns of one phase (x ≡ px mod s, so they share their
// valid kx taps) × 4 channels: register blocking without workgroup memory.

struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, kh: u32, kw: u32, stride: u32,
    pad: u32, ho: u32, wo: u32, has_bias: u32,
    groups_x: u32, quads: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> dst: array<f32>;

// x: (row = n·h + y, phase px, quad of 4 columns), y: channel tile of 4.
@compute @workgroup_size(16, 4, 1)
fn gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = P.stride;
    let per_row = s * P.quads;
    let idx = gid.x + gid.z * P.groups_x * 16u;
    let row = idx / per_row;
    let ci0 = gid.y * 4u;
    if (row >= P.n * P.h || ci0 >= P.c_in) {
        return;
    }
    let n = row / P.h;
    let y = row % P.h;
    let g = idx % per_row;
    let px = g / P.quads;
    let x0 = px + s * 4u * (g % P.quads);
    if (x0 >= P.w) {
        return;
    }
    let kk = P.kh * P.kw;
    let wstride = P.c_in * kk;
    var ci_of: array<u32, 4>;
    for (var i = 0u; i < 4u; i++) {
        ci_of[i] = min(ci0 + i, P.c_in - 1u);
    }
    let plane_o = P.ho * P.wo;
    var acc: array<vec4<f32>, 4>;
    for (var ky = (y + P.pad) % s; ky < P.kh; ky += s) {
        let ty = i32(y + P.pad) - i32(ky);
        if (ty < 0) {
            break;
        }
        let oy = u32(ty) / s;
        if (oy >= P.ho) {
            continue;
        }
        for (var kx = (px + P.pad) % s; kx < P.kw; kx += s) {
            // column j sits at x0 + j·s, so its source column is ox0 + j
            let tx = i32(x0 + P.pad) - i32(kx);
            let ox0 = select(-((-tx) / i32(s)), tx / i32(s), tx >= 0);
            var sidx: array<u32, 4>;
            var ok: array<bool, 4>;
            for (var j = 0u; j < 4u; j++) {
                let ox = ox0 + i32(j);
                ok[j] = ox >= 0 && ox < i32(P.wo) && x0 + j * s < P.w;
                sidx[j] = select(0u, n * P.c_out * plane_o + oy * P.wo + u32(max(ox, 0)), ok[j]);
            }
            let koff = ky * P.kw + kx;
            for (var co = 0u; co < P.c_out; co++) {
                let wb = co * wstride + koff;
                let wv = vec4<f32>(weight[wb + ci_of[0] * kk], weight[wb + ci_of[1] * kk],
                                   weight[wb + ci_of[2] * kk], weight[wb + ci_of[3] * kk]);
                let cofs = co * plane_o;
                for (var j = 0u; j < 4u; j++) {
                    let v = select(0.0, src[sidx[j] + select(0u, cofs, ok[j])], ok[j]);
                    acc[j] += v * wv;
                }
            }
        }
    }
    for (var j = 0u; j < 4u; j++) {
        let x = x0 + j * s;
        if (x >= P.w) {
            break;
        }
        for (var i = 0u; i < 4u; i++) {
            let ci = ci0 + i;
            if (ci < P.c_in) {
                var v = acc[j][i];
                if (P.has_bias != 0u) {
                    v += bias[ci];
                }
                dst[((n * P.c_in + ci) * P.h + y) * P.w + x] = v;
            }
        }
    }
}
