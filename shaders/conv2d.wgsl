// conv2d as implicit GEMM, register-blocked: each thread owns a 4×4 tile of the
// output (4 pixels × 4 channels), so every loaded value feeds 4 FMAs and no
// workgroup memory or barriers are needed (barriers are costly on lavapipe).
//
// Geometry (mirrors `ConvGeom` in src/shape.rs): image [n, c_in, h, w],
// weight [c_out, c_in, kh, kw], out [n, c_out, ho, wo].

struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, kh: u32, kw: u32, stride: u32,
    pad: u32, ho: u32, wo: u32, has_bias: u32,
    splits: u32, chunk: u32, groups_x: u32, _pad: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> image: array<f32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<storage, read> grad_out: array<f32>;
@group(0) @binding(6) var<storage, read_write> partial: array<f32>;

// out = conv(image, weight) + bias. GEMM M = n·ho·wo (x), N = c_out (y), K = c_in·kh·kw.
// Per-pixel state lives in vec4 lanes (not arrays) so it stays in registers.
@compute @workgroup_size(16, 4, 1)
fn forward(@builtin(global_invocation_id) gid: vec3<u32>) {
    let tile = gid.x + gid.z * P.groups_x * 16u;
    let plane = P.ho * P.wo;
    let m_total = P.n * plane;
    let m0 = tile * 4u;
    let co0 = gid.y * 4u;
    if (m0 >= m_total || co0 >= P.c_out) {
        return;
    }
    let kk = P.kh * P.kw;
    let k_total = P.c_in * kk;
    let hw = P.h * P.w;
    let m = min(vec4<u32>(m0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(m_total - 1u));
    let n_of = m / plane;
    let r_of = m % plane;
    let iy0 = vec4<i32>((r_of / P.wo) * P.stride) - i32(P.pad);
    let ix0 = vec4<i32>((r_of % P.wo) * P.stride) - i32(P.pad);
    let base = n_of * (P.c_in * hw);
    let wrow = min(vec4<u32>(co0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.c_out - 1u)) * k_total;
    let hi = vec4<i32>(i32(P.h));
    let wi = vec4<i32>(i32(P.w));
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var ci = 0u; ci < P.c_in; ci++) {
        let cbase = base + ci * hw;
        for (var ky = 0u; ky < P.kh; ky++) {
            let iy = iy0 + i32(ky);
            let row_ok = iy >= vec4<i32>(0) & iy < hi;
            let rbase = cbase + vec4<u32>(max(iy, vec4<i32>(0))) * P.w;
            for (var kx = 0u; kx < P.kw; kx++) {
                let kidx = ci * kk + ky * P.kw + kx;
                let wv = vec4<f32>(weight[wrow.x + kidx], weight[wrow.y + kidx],
                                   weight[wrow.z + kidx], weight[wrow.w + kidx]);
                let ix = ix0 + i32(kx);
                let ok = row_ok & ix >= vec4<i32>(0) & ix < wi;
                let idx = select(vec4<u32>(0u), rbase + vec4<u32>(max(ix, vec4<i32>(0))), ok);
                let v = select(vec4<f32>(0.0), vec4<f32>(image[idx.x], image[idx.y], image[idx.z], image[idx.w]), ok);
                a0 += v.x * wv;
                a1 += v.y * wv;
                a2 += v.z * wv;
                a3 += v.w * wv;
            }
        }
    }
    var b = vec4<f32>(0.0);
    if (P.has_bias != 0u) {
        let c = min(vec4<u32>(co0) + vec4<u32>(0u, 1u, 2u, 3u), vec4<u32>(P.c_out - 1u));
        b = vec4<f32>(bias[c.x], bias[c.y], bias[c.z], bias[c.w]);
    }
    store_tile(m0, m_total, co0, n_of, r_of, plane, a0 + b, a1 + b, a2 + b, a3 + b);
}

// Writes acc_j (4 channels from co0) for the valid pixels j of a tile.
fn store_tile(m0: u32, m_total: u32, co0: u32, n_of: vec4<u32>, r_of: vec4<u32>, plane: u32,
              a0: vec4<f32>, a1: vec4<f32>, a2: vec4<f32>, a3: vec4<f32>) {
    let accs = array<vec4<f32>, 4>(a0, a1, a2, a3);
    for (var j = 0u; j < 4u; j++) {
        if (m0 + j >= m_total) {
            break;
        }
        for (var i = 0u; i < 4u; i++) {
            let co = co0 + i;
            if (co < P.c_out) {
                out[(n_of[j] * P.c_out + co) * plane + r_of[j]] = accs[j][i];
            }
        }
    }
}

// partial[split, co, k] = Σ over this split's share of m = (n, oy, ox) of
// grad_out[n, co, oy, ox] · image[n, ci, oy·s − p + ky, ox·s − p + kx], k = (ci, ky, kx).
// GEMM M = c_out (y), N = c_in·kh·kw (x), K = n·ho·wo split into `splits` chunks (z);
// the chunks are summed in order afterwards (reduce.wgsl), so no float atomics.
@compute @workgroup_size(16, 4, 1)
fn backward_filter(@builtin(global_invocation_id) gid: vec3<u32>) {
    let kk = P.kh * P.kw;
    let k_total = P.c_in * kk;
    let k0 = gid.x * 4u;
    let co0 = gid.y * 4u;
    let split = gid.z;
    if (k0 >= k_total || co0 >= P.c_out) {
        return;
    }
    let plane = P.ho * P.wo;
    let m_total = P.n * plane;
    let m_begin = split * P.chunk;
    let m_end = min(m_total, m_begin + P.chunk);
    var ci_of: array<u32, 4>;
    var ky_of: array<i32, 4>;
    var kx_of: array<i32, 4>;
    for (var j = 0u; j < 4u; j++) {
        let k = min(k0 + j, k_total - 1u);
        ci_of[j] = k / kk;
        ky_of[j] = i32((k % kk) / P.kw) - i32(P.pad);
        kx_of[j] = i32(k % P.kw) - i32(P.pad);
    }
    var co_of: array<u32, 4>;
    for (var i = 0u; i < 4u; i++) {
        co_of[i] = min(co0 + i, P.c_out - 1u);
    }
    var acc: array<vec4<f32>, 4>;
    if (m_begin < m_end) {
        var n = m_begin / plane;
        var oy = (m_begin % plane) / P.wo;
        var ox = m_begin % P.wo;
        for (var m = m_begin; m < m_end; m++) {
            let gbase = n * P.c_out * plane + oy * P.wo + ox;
            let g = vec4<f32>(grad_out[gbase + co_of[0] * plane], grad_out[gbase + co_of[1] * plane],
                              grad_out[gbase + co_of[2] * plane], grad_out[gbase + co_of[3] * plane]);
            let sy = i32(oy * P.stride);
            let sx = i32(ox * P.stride);
            for (var j = 0u; j < 4u; j++) {
                let iy = sy + ky_of[j];
                let ix = sx + kx_of[j];
                let inside = iy >= 0 && iy < i32(P.h) && ix >= 0 && ix < i32(P.w);
                let idx = ((n * P.c_in + ci_of[j]) * P.h + u32(max(iy, 0))) * P.w + u32(max(ix, 0));
                let v = select(0.0, image[select(0u, idx, inside)], inside);
                acc[j] += v * g;
            }
            ox += 1u;
            if (ox == P.wo) {
                ox = 0u;
                oy += 1u;
                if (oy == P.ho) {
                    oy = 0u;
                    n += 1u;
                }
            }
        }
    }
    for (var j = 0u; j < 4u; j++) {
        if (k0 + j >= k_total) {
            break;
        }
        for (var i = 0u; i < 4u; i++) {
            if (co0 + i < P.c_out) {
                partial[(split * P.c_out + co0 + i) * k_total + k0 + j] = acc[j][i];
            }
        }
    }
}
