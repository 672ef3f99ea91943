// Operand layout for the conv GEMMs (gemm.wgsl), which want padded, reduction-major
// matrices it can read with vec4 loads and no bounds checks:
//
//   im2col   image [n, c_in, h, w] → col, a [rows, width] matrix (width a multiple of 4,
//            padding columns zero) holding image[img, ci, oy·s − p + ky, ox·s − p + kx]
//            (zero outside the image) at k = (ci, ky, kx), pixel = (img, oy, ox):
//            k-major (row k, column pixel) or pixel-major (row pixel, column k).
//   relayout dst[i, j] = src[(i / di)·si1 + (i % di)·si0 + (j / dj)·sj1 + (j % dj)·sj0],
//            a [rows, width] matrix again (zero for j ≥ cols): weight transposes and
//            [n, c, plane] ↔ [c, n·plane] reorders of conv outputs/gradients.
//   col2im   the gather back: dx[img, ci, y, x] = Σ over the taps (ky, kx) with
//            (y + p − ky) % s == 0 (and x likewise) landing inside the out side of
//            colgrad[(ci, ky, kx), (img, oy, ox)] (k-major, row width `width`), + bias[ci].
//            Every output sums its own taps in a fixed order: no atomics, deterministic.
//
// Each im2col / relayout thread writes one vec4 (4 consecutive columns).

struct Params {
    n: u32, c_in: u32, h: u32, w: u32,
    c_out: u32, kh: u32, kw: u32, stride: u32,
    pad: u32, ho: u32, wo: u32, has_bias: u32,
    rows: u32, cols: u32, width: u32, groups_x: u32,
    di: u32, si1: u32, si0: u32, k_major: u32,
    dj: u32, sj1: u32, sj0: u32, _p: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

fn image_at(k: u32, pixel: u32) -> f32 {
    let kk = P.kh * P.kw;
    let plane = P.ho * P.wo;
    let ci = k / kk;
    let ky = (k % kk) / P.kw;
    let kx = k % P.kw;
    let img = pixel / plane;
    let oy = (pixel % plane) / P.wo;
    let ox = pixel % P.wo;
    let iy = i32(oy * P.stride + ky) - i32(P.pad);
    let ix = i32(ox * P.stride + kx) - i32(P.pad);
    if (iy < 0 || iy >= i32(P.h) || ix < 0 || ix >= i32(P.w)) {
        return 0.0;
    }
    return src[((img * P.c_in + ci) * P.h + u32(iy)) * P.w + u32(ix)];
}

// x (+ z): vec4 index into dst, row-major over [rows, width / 4].
@compute @workgroup_size(64, 1, 1)
fn im2col(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.z * P.groups_x * 64u;
    let w4 = P.width / 4u;
    if (q >= P.rows * w4) {
        return;
    }
    let i = q / w4;
    let j0 = (q % w4) * 4u;
    var v = vec4<f32>(0.0);
    for (var t = 0u; t < 4u; t++) {
        let j = j0 + t;
        if (j < P.cols) {
            if (P.k_major != 0u) {
                v[t] = image_at(i, j);
            } else {
                v[t] = image_at(j, i);
            }
        }
    }
    dst[q] = v;
}

@compute @workgroup_size(64, 1, 1)
fn relayout(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.z * P.groups_x * 64u;
    let w4 = P.width / 4u;
    if (q >= P.rows * w4) {
        return;
    }
    let i = q / w4;
    let j0 = (q % w4) * 4u;
    let ibase = (i / P.di) * P.si1 + (i % P.di) * P.si0;
    var v = vec4<f32>(0.0);
    for (var t = 0u; t < 4u; t++) {
        let j = j0 + t;
        if (j < P.cols) {
            v[t] = src[ibase + (j / P.dj) * P.sj1 + (j % P.dj) * P.sj0];
        }
    }
    dst[q] = v;
}

// x (+ z): one image-side element each; src is colgrad here.
@compute @workgroup_size(64, 1, 1)
fn col2im(@builtin(global_invocation_id) gid: vec3<u32>) {
    let e = gid.x + gid.z * P.groups_x * 64u;
    let hw = P.h * P.w;
    if (e >= P.n * P.c_in * hw) {
        return;
    }
    let x = e % P.w;
    let y = (e / P.w) % P.h;
    let ci = (e / hw) % P.c_in;
    let img = e / (hw * P.c_in);
    let s = P.stride;
    let plane = P.ho * P.wo;
    var acc = 0.0;
    for (var ky = (y + P.pad) % s; ky < P.kh; ky += s) {
        let ty = i32(y + P.pad) - i32(ky);
        if (ty < 0) {
            break;
        }
        let oy = u32(ty) / s;
        if (oy >= P.ho) {
            continue;
        }
        for (var kx = (x + P.pad) % s; kx < P.kw; kx += s) {
            let tx = i32(x + P.pad) - i32(kx);
            if (tx < 0) {
                break;
            }
            let ox = u32(tx) / s;
            if (ox >= P.wo) {
                continue;
            }
            let k = (ci * P.kh + ky) * P.kw + kx;
            acc += src[k * P.width + img * plane + oy * P.wo + ox];
        }
    }
    if (P.has_bias != 0u) {
        acc += bias[ci];
    }
    out[e] = acc;
}
