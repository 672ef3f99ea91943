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

// Value of the im2col matrix at k = (ci, ky, kx), pixel = (img, oy, ox).
fn tap(ci: u32, ky: u32, kx: u32, img: u32, oy: u32, ox: u32) -> f32 {
    let iy = i32(oy * P.stride + ky) - i32(P.pad);
    let ix = i32(ox * P.stride + kx) - i32(P.pad);
    if (iy < 0 || iy >= i32(P.h) || ix < 0 || ix >= i32(P.w)) {
        return 0.0;
    }
    return src[((img * P.c_in + ci) * P.h + u32(iy)) * P.w + u32(ix)];
}

// Integer division by a runtime value is a per-lane scalar loop on llvmpipe, so each
// thread of im2col / relayout writes 16 consecutive columns (4 vec4), decomposing its
// first column once and stepping the rest with carries.
const RUN: u32 = 16u;

// x (+ z): one run of 16 columns of one row of dst.
@compute @workgroup_size(64, 1, 1)
fn im2col(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.z * P.groups_x * 64u;
    let runs = (P.width + RUN - 1u) / RUN;
    if (q >= P.rows * runs) {
        return;
    }
    let i = q / runs;
    let j0 = (q % runs) * RUN;
    let kk = P.kh * P.kw;
    let plane = P.ho * P.wo;
    // k = (ci, ky, kx) and pixel = (img, oy, ox); the column index steps one of them
    var k = j0;
    var pixel = i;
    if (P.k_major != 0u) {
        k = i;
        pixel = j0;
    }
    var ci = k / kk;
    var ky = (k % kk) / P.kw;
    var kx = k % P.kw;
    var img = pixel / plane;
    var oy = (pixel % plane) / P.wo;
    var ox = pixel % P.wo;
    for (var v4 = 0u; v4 < RUN / 4u; v4++) {
        let jv = j0 + v4 * 4u;
        if (jv >= P.width) {
            break;
        }
        var v = vec4<f32>(0.0);
        for (var t = 0u; t < 4u; t++) {
            if (jv + t < P.cols) {
                v[t] = tap(ci, ky, kx, img, oy, ox);
            }
            if (P.k_major != 0u) {
                ox += 1u;
                if (ox == P.wo) {
                    ox = 0u;
                    oy += 1u;
                    if (oy == P.ho) {
                        oy = 0u;
                        img += 1u;
                    }
                }
            } else {
                kx += 1u;
                if (kx == P.kw) {
                    kx = 0u;
                    ky += 1u;
                    if (ky == P.kh) {
                        ky = 0u;
                        ci += 1u;
                    }
                }
            }
        }
        dst[(i * P.width + jv) / 4u] = v;
    }
}

@compute @workgroup_size(64, 1, 1)
fn relayout(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.z * P.groups_x * 64u;
    let runs = (P.width + RUN - 1u) / RUN;
    if (q >= P.rows * runs) {
        return;
    }
    let i = q / runs;
    let j0 = (q % runs) * RUN;
    let ibase = (i / P.di) * P.si1 + (i % P.di) * P.si0;
    var jq = j0 / P.dj;
    var jr = j0 % P.dj;
    for (var v4 = 0u; v4 < RUN / 4u; v4++) {
        let jv = j0 + v4 * 4u;
        if (jv >= P.width) {
            break;
        }
        var v = vec4<f32>(0.0);
        for (var t = 0u; t < 4u; t++) {
            if (jv + t < P.cols) {
                v[t] = src[ibase + jq * P.sj1 + jr * P.sj0];
            }
            jr += 1u;
            if (jr == P.dj) {
                jr = 0u;
                jq += 1u;
            }
        }
        dst[(i * P.width + jv) / 4u] = v;
    }
}

// x (+ z): a run of 16 columns x of one image-side row (img, ci, y); src is colgrad.
// The taps of (y, x) are ky = (y + p) % s + t·s with oy = (y + p) / s − t (x alike), so
// the x phase and quotient step with a carry instead of dividing per element.
@compute @workgroup_size(64, 1, 1)
fn col2im(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.z * P.groups_x * 64u;
    let runs = (P.w + RUN - 1u) / RUN;
    let row = q / runs;
    if (row >= P.n * P.c_in * P.h) {
        return;
    }
    let x0 = (q % runs) * RUN;
    let y = row % P.h;
    let ci = (row / P.h) % P.c_in;
    let img = row / (P.h * P.c_in);
    let s = P.stride;
    let plane = P.ho * P.wo;
    let ky0 = (y + P.pad) % s;
    let oy0 = (y + P.pad) / s;
    var kx0 = (x0 + P.pad) % s;
    var ox0 = (x0 + P.pad) / s;
    var add = 0.0;
    if (P.has_bias != 0u) {
        add = bias[ci];
    }
    let x1 = min(P.w, x0 + RUN);
    for (var x = x0; x < x1; x++) {
        var acc = 0.0;
        var ky = ky0;
        for (var ty = 0u; ty <= oy0 && ky < P.kh; ty++) {
            let oy = oy0 - ty;
            if (oy < P.ho) {
                let rbase = ((ci * P.kh + ky) * P.kw) * P.width + img * plane + oy * P.wo;
                var kx = kx0;
                for (var tx = 0u; tx <= ox0 && kx < P.kw; tx++) {
                    let ox = ox0 - tx;
                    if (ox < P.wo) {
                        acc += src[rbase + kx * P.width + ox];
                    }
                    kx += s;
                }
            }
            ky += s;
        }
        out[row * P.w + x] = acc + add;
        kx0 += 1u;
        if (kx0 == s) {
            kx0 = 0u;
            ox0 += 1u;
        }
    }
}
