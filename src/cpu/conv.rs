//! Convolution on the CPU: im2col + sgemm over groups of images, with rayon.
//!
//! The three primitives of [`ConvGeom`] serve conv2d and conv_transpose2d in
//! both directions (see `shape.rs`). Images are processed in groups whose columns
//! (`group · ho · wo`) are laid side by side, so each primitive is a few large GEMMs
//! instead of one small GEMM per image: the deep layers have only 4×4 or 8×8 output
//! pixels, where per-image GEMMs are memory-bound (the weights are repacked for every
//! image), while large layers run groups in parallel with one thread per GEMM. The
//! group size depends only on the geometry, and each output element's sum runs in a
//! fixed order, so results do not depend on the thread count.
//!
//! The copies around the GEMMs are most of what is not GEMM: im2col and col2im work on
//! the input's stride² phases (`Phases`), so a strided conv copies and adds contiguous
//! runs, and the scratch matrices come from a pool (`Scratch`) instead of a fresh
//! zero-filled allocation per call. Where the out-side rows are no wider than a kernel row
//! (the 4×4 → 8×8 layers), the input gradient forms its unrolled matrix as rows and adds
//! them back window by window (`row2im`): the GEMM runs faster in that layout and
//! col2im's runs would be as short. Each of these passes is metered for `loopgan bench`'s
//! breakdown (`pass`), as every sgemm call is.

use super::gemm::{sgemm, Mat};
use super::pool;
use super::simd::multiversion;
use crate::profile;
use crate::shape::ConvGeom;
use rayon::prelude::*;
use std::cell::Cell;
use std::ops::{Deref, DerefMut};

thread_local! {
    /// Threads the running group was given ([`for_groups`]; 0 outside a group).
    static GROUP_THREADS: Cell<usize> = const { Cell::new(0) };
}

/// Meters one call of the pass `name` for `loopgan bench` ([`profile::pass_scope`]): its
/// wall time × the threads its group was given (all of the pool's outside a group).
fn pass(name: &'static str) -> profile::PassScope {
    profile::pass_scope(name, || match GROUP_THREADS.with(Cell::get) {
        0 => rayon::current_num_threads(),
        t => t,
    })
}

/// Runs `f` with [`GROUP_THREADS`] set to `threads`.
fn in_group<T>(threads: usize, f: impl FnOnce() -> T) -> T {
    let was = GROUP_THREADS.with(|t| t.replace(threads));
    let out = f();
    GROUP_THREADS.with(|t| t.set(was));
    out
}

/// Columns per GEMM the group size aims for: enough for the gemm crate to run at speed,
/// few enough that a group's im2col buffer stays near the caches.
const TARGET_COLUMNS: usize = 512;
/// Largest im2col buffer, in floats (64 MiB).
const MAX_COL_FLOATS: usize = 16 << 20;

/// A scratch matrix (an im2col / im2row matrix, a GEMM result, a channel-major copy) that
/// its user overwrites in full before reading, from [`super::pool`] and back to it when
/// dropped: a conv does not zero-fill (or page-fault in) megabytes it is about to overwrite.
struct Scratch(Vec<f32>);

impl Scratch {
    /// `len` floats of unspecified (earlier) contents.
    fn new(len: usize) -> Self {
        Scratch(pool::take(len))
    }
}

impl Deref for Scratch {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        pool::recycle(std::mem::take(&mut self.0));
    }
}

/// Images per group: about [`TARGET_COLUMNS`] columns, within [`MAX_COL_FLOATS`].
fn group_size(g: &ConvGeom) -> usize {
    let p = (g.ho * g.wo).max(1);
    let by_columns = TARGET_COLUMNS.div_ceil(p);
    let by_memory = (MAX_COL_FLOATS / (g.k() * p).max(1)).max(1);
    by_columns.min(by_memory).clamp(1, g.n.max(1))
}

/// Runs `f(first_image, count, out_chunk, gemm_threads)` for each group of `size` images,
/// whose results fill `per_image` values each of `out`: groups in parallel with
/// single-threaded GEMMs when there are enough of them, else one after the other with
/// multi-threaded GEMMs.
fn for_groups(size: usize, out: &mut [f32], per_image: usize, f: impl Fn(usize, usize, &mut [f32], usize) + Sync) {
    let threads = rayon::current_num_threads();
    let chunk = size * per_image;
    if out.len().div_ceil(chunk.max(1)) >= threads {
        out.par_chunks_mut(chunk).enumerate().for_each(|(i, o)| in_group(1, || f(i * size, o.len() / per_image, o, 1)));
    } else {
        out.chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, o)| in_group(threads, || f(i * size, o.len() / per_image, o, threads)));
    }
}

/// The outputs `o < n_out` whose input `o·stride + offset` lies in `0..len`: a range
/// `lo..hi`, so the copies below run their interior without a bounds test per element.
fn valid(n_out: usize, stride: usize, offset: isize, len: usize) -> std::ops::Range<usize> {
    let s = stride as isize;
    let lo = if offset >= 0 { 0 } else { (-offset + s - 1) / s };
    let hi = if len as isize <= offset { 0 } else { (len as isize - offset + s - 1) / s };
    let hi = (hi as usize).min(n_out);
    (lo as usize).min(hi)..hi
}

/// The stride² phases of a `[h, w]` plane: phase `(ry, rx)` holds the pixels
/// `(a·s + ry, b·s + rx)` as a `[hp, wp]` plane, `hp = ⌈h/s⌉`, `wp = ⌈w/s⌉` (entries past the
/// plane's edge are left as they were and never read). Row `oy` of an im2col row
/// `(ky, kx)` reads input columns `ox·s + kx − padding`: one phase, contiguous in `ox`, so
/// [`im2col`] and [`col2im`] copy and add whole runs instead of every s-th value.
#[derive(Clone, Copy)]
struct Phases {
    s: usize,
    hp: usize,
    wp: usize,
}

impl Phases {
    fn of(g: &ConvGeom) -> Self {
        let s = g.stride.max(1);
        Phases { s, hp: g.h.div_ceil(s), wp: g.w.div_ceil(s) }
    }
    /// Floats per channel: `s² · hp · wp`.
    fn len(self) -> usize {
        self.s * self.s * self.hp * self.wp
    }
    /// The phase of input row or column `o·s + t` (t = k − padding, may be negative) and its
    /// offset: index `o + q` of phase `r`.
    fn split(self, t: isize) -> (usize, isize) {
        let s = self.s as isize;
        (t.rem_euclid(s) as usize, t.div_euclid(s))
    }
}

multiversion! {
    /// Splits `src: [h, w]` into its phases `dst: [s, s, hp, wp]` (see [`Phases`]).
    fn split_phases / split_phases_on(ph: Phases, h: usize, w: usize, src: &[f32], dst: &mut [f32]) {
        let pp = ph.hp * ph.wp;
        for (iy, row) in src.chunks_exact(w).take(h).enumerate() {
            let (ry, a) = (iy % ph.s, iy / ph.s);
            if ph.s == 2 {
                let (p0, p1) = dst[ry * 2 * pp..].split_at_mut(pp);
                let (p0, p1) = (&mut p0[a * ph.wp..][..ph.wp], &mut p1[a * ph.wp..][..ph.wp]);
                for ((e, o), pair) in p0.iter_mut().zip(p1.iter_mut()).zip(row.chunks_exact(2)) {
                    *e = pair[0];
                    *o = pair[1];
                }
                if w % 2 == 1 {
                    p0[w / 2] = row[w - 1];
                }
            } else {
                for (ix, &v) in row.iter().enumerate() {
                    dst[(ry * ph.s + ix % ph.s) * pp + a * ph.wp + ix / ph.s] = v;
                }
            }
        }
    }
}

multiversion! {
    /// The inverse of [`split_phases`]: `src: [s, s, hp, wp]` → `dst: [h, w]`.
    fn merge_phases / merge_phases_on(ph: Phases, h: usize, w: usize, src: &[f32], dst: &mut [f32]) {
        let pp = ph.hp * ph.wp;
        for (iy, row) in dst.chunks_exact_mut(w).take(h).enumerate() {
            let (ry, a) = (iy % ph.s, iy / ph.s);
            if ph.s == 2 {
                let (p0, p1) = src[ry * 2 * pp..].split_at(pp);
                let (p0, p1) = (&p0[a * ph.wp..][..ph.wp], &p1[a * ph.wp..][..ph.wp]);
                for ((&e, &o), pair) in p0.iter().zip(p1).zip(row.chunks_exact_mut(2)) {
                    pair[0] = e;
                    pair[1] = o;
                }
                if w % 2 == 1 {
                    row[w - 1] = p0[w / 2];
                }
            } else {
                for (ix, v) in row.iter_mut().enumerate() {
                    *v = src[(ry * ph.s + ix % ph.s) * pp + a * ph.wp + ix / ph.s];
                }
            }
        }
    }
}

multiversion! {
    /// Row `row = (ci, ky, kx)` of [`im2col`]'s matrix, `dst: [count·ho·wo]`, from the
    /// images' phases `phases: [count, c_in, s, s, hp, wp]`.
    fn im2col_row / im2col_row_on(g: &ConvGeom, ph: Phases, phases: &[f32], row: usize, dst: &mut [f32]) {
        let (p, pp, pc) = (g.ho * g.wo, ph.hp * ph.wp, ph.len());
        let (ci, ky, kx) = (row / (g.kh * g.kw), row / g.kw % g.kh, row % g.kw);
        let xs = valid(g.wo, g.stride, kx as isize - g.padding as isize, g.w);
        let ys = valid(g.ho, g.stride, ky as isize - g.padding as isize, g.h);
        let (ry, qy) = ph.split(ky as isize - g.padding as isize);
        let (rx, qx) = ph.split(kx as isize - g.padding as isize);
        for (j, dst) in dst.chunks_exact_mut(p).enumerate() {
            let phase = &phases[(j * g.c_in + ci) * pc + (ry * ph.s + rx) * pp..][..pp];
            for (oy, d) in dst.chunks_exact_mut(g.wo).enumerate() {
                if !ys.contains(&oy) || xs.is_empty() {
                    d.fill(0.0);
                    continue;
                }
                let a = (oy as isize + qy) as usize;
                let b = (xs.start as isize + qx) as usize;
                d[..xs.start].fill(0.0);
                d[xs.end..].fill(0.0);
                d[xs.clone()].copy_from_slice(&phase[a * ph.wp + b..][..xs.len()]);
            }
        }
    }
}

/// Unrolls images `[count, c_in, h, w]` into `col: [c_in·kh·kw, count·ho·wo]` (zeros at
/// padding); image j fills columns `j·ho·wo ..`.
fn im2col(g: &ConvGeom, images: &[f32], count: usize, col: &mut [f32]) {
    let _p = pass("im2col");
    let (p, plane, ph) = (g.ho * g.wo, g.h * g.w, Phases::of(g));
    let mut split;
    let phases: &[f32] = if ph.s == 1 {
        images
    } else {
        split = Scratch::new(count * g.c_in * ph.len());
        split.par_chunks_mut(ph.len()).zip(images.par_chunks(plane)).for_each(|(d, src)| {
            split_phases(ph, g.h, g.w, src, d);
        });
        &split
    };
    col.par_chunks_mut(count * p).enumerate().for_each(|(row, dst)| im2col_row(g, ph, phases, row, dst));
}

/// Unrolls images `[count, c_in, h, w]` into `rows: [count·ho·wo, c_in·kh·kw]`, the
/// transpose of [`im2col`]'s matrix (zeros at padding): the weight gradient's right-hand
/// operand in the layout the sgemm reads fastest. One task per output row (image j, row oy),
/// filled pixel by pixel or input row by input row, whichever measured faster for the
/// channel count ([`BY_PIXEL_FROM`]).
fn im2row(g: &ConvGeom, images: &[f32], count: usize, rows: &mut [f32]) {
    let _p = pass("im2row");
    im2row_in(g, images, count, rows, g.c_in >= BY_PIXEL_FROM)
}

/// [`im2row`], pixel by pixel when `by_pixel`, else input row by input row.
fn im2row_in(g: &ConvGeom, images: &[f32], count: usize, rows: &mut [f32], by_pixel: bool) {
    debug_assert_eq!(rows.len(), count * g.ho * g.wo * g.k());
    // the pixels whose whole kernel row lies inside the image: a plain kw-float copy each
    let pad = g.padding as isize;
    let first = valid(g.wo, g.stride, -pad, g.w);
    let last = valid(g.wo, g.stride, g.kw as isize - 1 - pad, g.w);
    let inner = first.start.max(last.start)..first.end.min(last.end);
    rows.par_chunks_mut(g.wo * g.k()).enumerate().for_each(|(r, dst)| match (g.kw, by_pixel) {
        // the model's kernels: a constant width, so each copy is one 16-byte move
        (4, true) => im2row_by_pixel(g, 4, &inner, images, r, dst),
        (4, false) => im2row_by_row(g, 4, &inner, images, r, dst),
        (kw, true) => im2row_by_pixel(g, kw, &inner, images, r, dst),
        (kw, false) => im2row_by_row(g, kw, &inner, images, r, dst),
    });
}

/// Input channels from which [`im2row`] fills its rows pixel by pixel ([`im2row_by_pixel`])
/// rather than input row by input row ([`im2row_by_row`]). Measured on the Xeon (AVX-512F,
/// backward_filter, one process, interleaved, min of 21): by pixel 1.17–1.18× at 64
/// channels of 32×32, 1.02–1.06× at the Nordland size's 32–128 channels, 0.95–1.03× at 128
/// and 256; by row 1.05–1.35× for the 1- and 3-channel first layers.
const BY_PIXEL_FROM: usize = 16;

/// Output row `r = j·ho + oy` of [`im2row`], `dst: [wo, c_in·kh·kw]`, one output pixel at a
/// time: each pixel's `k` values are written in order, from the `c_in·kh` input rows of
/// the window band (a few KiB, which stay in L1).
#[inline(always)]
fn im2row_by_pixel(g: &ConvGeom, kw: usize, inner: &std::ops::Range<usize>, images: &[f32], r: usize, dst: &mut [f32]) {
    let (k, plane, kk) = (g.k(), g.h * g.w, g.kh * kw);
    let (j, oy) = (r / g.ho, r % g.ho);
    let img = &images[j * g.c_in * plane..][..g.c_in * plane];
    for (ox, d) in dst.chunks_exact_mut(k).enumerate() {
        let left = (ox * g.stride) as isize - g.padding as isize;
        let fast = inner.contains(&ox);
        for ky in 0..g.kh {
            let iy = (oy * g.stride + ky) as isize - g.padding as isize;
            if iy < 0 || iy >= g.h as isize {
                for ci in 0..g.c_in {
                    d[ci * kk + ky * kw..][..kw].fill(0.0);
                }
                continue;
            }
            let base = iy as usize * g.w;
            for ci in 0..g.c_in {
                let dd = &mut d[ci * kk + ky * kw..][..kw];
                let src = &img[ci * plane + base..][..g.w];
                if fast {
                    dd.copy_from_slice(&src[left as usize..][..kw]);
                } else {
                    for (kx, v) in dd.iter_mut().enumerate() {
                        let ix = left + kx as isize;
                        *v = if ix >= 0 && ix < g.w as isize { src[ix as usize] } else { 0.0 };
                    }
                }
            }
        }
    }
}

/// Output row `r = j·ho + oy` of [`im2row`], `dst: [wo, c_in·kh·kw]`, one input row at a
/// time: each row `(ci, iy)` is read once, along the output pixels.
#[inline(always)]
fn im2row_by_row(g: &ConvGeom, kw: usize, inner: &std::ops::Range<usize>, images: &[f32], r: usize, dst: &mut [f32]) {
    let (k, plane, kk) = (g.k(), g.h * g.w, g.kh * kw);
    let (j, oy) = (r / g.ho, r % g.ho);
    let img = &images[j * g.c_in * plane..][..g.c_in * plane];
    for ci in 0..g.c_in {
        for ky in 0..g.kh {
            let at = ci * kk + ky * kw;
            let iy = (oy * g.stride + ky) as isize - g.padding as isize;
            if iy < 0 || iy >= g.h as isize {
                dst.chunks_exact_mut(k).for_each(|d| d[at..at + kw].fill(0.0));
                continue;
            }
            let src = &img[ci * plane + iy as usize * g.w..][..g.w];
            for (ox, d) in dst.chunks_exact_mut(k).enumerate() {
                let d = &mut d[at..at + kw];
                let left = (ox * g.stride) as isize - g.padding as isize;
                if inner.contains(&ox) {
                    d.copy_from_slice(&src[left as usize..][..kw]);
                } else {
                    for (kx, v) in d.iter_mut().enumerate() {
                        let ix = left + kx as isize;
                        *v = if ix >= 0 && ix < g.w as isize { src[ix as usize] } else { 0.0 };
                    }
                }
            }
        }
    }
}

multiversion! {
    /// Adds the rows `(ci, ·, ·)` of [`col2im`]'s matrix (`cols` columns), image j's
    /// columns, into channel ci's phases `q: [s, s, hp, wp]` (zeroed by the caller): each
    /// value gets its terms in `(ky, kx)` order, as a plain scatter-add would.
    fn col2im_plane / col2im_plane_on(g: &ConvGeom, ph: Phases, col: &[f32], cols: usize, j: usize, ci: usize, q: &mut [f32]) {
        let (p, pp) = (g.ho * g.wo, ph.hp * ph.wp);
        for ky in 0..g.kh {
            let ys = valid(g.ho, g.stride, ky as isize - g.padding as isize, g.h);
            let (ry, qy) = ph.split(ky as isize - g.padding as isize);
            for kx in 0..g.kw {
                let xs = valid(g.wo, g.stride, kx as isize - g.padding as isize, g.w);
                if xs.is_empty() {
                    continue;
                }
                let (rx, qx) = ph.split(kx as isize - g.padding as isize);
                let row = &col[((ci * g.kh + ky) * g.kw + kx) * cols + j * p..][..p];
                let phase = &mut q[(ry * ph.s + rx) * pp..][..pp];
                let b = (xs.start as isize + qx) as usize;
                for oy in ys.clone() {
                    let a = (oy as isize + qy) as usize;
                    let src = &row[oy * g.wo..][..g.wo][xs.clone()];
                    for (d, v) in phase[a * ph.wp + b..][..src.len()].iter_mut().zip(src) {
                        *d += v;
                    }
                }
            }
        }
    }
}

/// Adds `col: [c_in·kh·kw, count·ho·wo]` back into images `[count, c_in, h, w]` (the
/// adjoint of [`im2col`]; `images` is overwritten), one channel of one image per task.
fn col2im(g: &ConvGeom, col: &[f32], count: usize, images: &mut [f32]) {
    let _p = pass("col2im");
    let (plane, ph, cols) = (g.h * g.w, Phases::of(g), count * g.ho * g.wo);
    images.par_chunks_mut(plane).enumerate().for_each(|(i, dst)| {
        let (j, ci) = (i / g.c_in, i % g.c_in);
        if ph.s == 1 {
            // one phase: the plane itself
            dst.fill(0.0);
            col2im_plane(g, ph, col, cols, j, ci, dst);
        } else {
            let mut q = vec![0.0f32; ph.len()];
            col2im_plane(g, ph, col, cols, j, ci, &mut q);
            merge_phases(ph, g.h, g.w, &q, dst);
        }
    });
}

/// Whether [`backward_data`] forms its unrolled image-side matrix as rows `[count·ho·wo, k]`
/// (then [`row2im`]) rather than as [`col2im`]'s `[k, count·ho·wo]`: when the out-side rows
/// are no wider than a kernel row, col2im's contiguous runs are as short as row2im's window
/// rows, and the GEMM writing rows is the faster of the two (4×4 → 8×8 at the paper's
/// size: 1.21–1.55× for the whole op, 1.23× for the GEMM alone; at 8 wide a wash, at 16 and
/// 32 wide col2im wins).
fn rows_first(g: &ConvGeom) -> bool {
    g.wo <= g.kw
}

/// The part of output pixel `(oy, ox)`'s kernel window inside the image: the kernel rows
/// `kys` and columns `kxs` whose input row `top + ky` and column `left + kx` exist, so
/// [`row2im`] adds each window row as one run.
struct Window {
    top: isize,
    left: isize,
    kys: std::ops::Range<usize>,
    kxs: std::ops::Range<usize>,
}

impl Window {
    fn at(g: &ConvGeom, oy: usize, ox: usize) -> Self {
        let top = (oy * g.stride) as isize - g.padding as isize;
        let left = (ox * g.stride) as isize - g.padding as isize;
        Window { top, left, kys: valid(g.kh, 1, top, g.h), kxs: valid(g.kw, 1, left, g.w) }
    }

    /// Whether kernel row `ky` has any inside columns.
    fn has_row(&self, ky: usize) -> bool {
        self.kys.contains(&ky) && !self.kxs.is_empty()
    }

    /// Index in an `[h, w]` plane of kernel row `ky`'s first inside column (see [`Window::has_row`]).
    fn start(&self, g: &ConvGeom, ky: usize) -> usize {
        (self.top + ky as isize) as usize * g.w + (self.left + self.kxs.start as isize) as usize
    }
}

/// `dst += src` for one kernel window's row: a fixed 4-wide add for the model's kernels.
#[inline(always)]
fn add_window(dst: &mut [f32], src: &[f32]) {
    match (<&mut [f32; 4]>::try_from(&mut *dst), <&[f32; 4]>::try_from(src)) {
        (Ok(d), Ok(s)) => {
            for (d, s) in d.iter_mut().zip(s) {
                *d += s;
            }
        }
        _ => dst.iter_mut().zip(src).for_each(|(d, s)| *d += s),
    }
}

multiversion! {
    /// Adds image j's windows of `rows: [cols, c_in·kh·kw]` for channel ci into its plane
    /// `dst: [h, w]` (zeroed here), pixel by pixel in (oy, ox) order.
    fn row2im_plane / row2im_plane_on(g: &ConvGeom, rows: &[f32], j: usize, ci: usize, dst: &mut [f32]) {
        let (k, p, kk) = (g.k(), g.ho * g.wo, g.kh * g.kw);
        dst.fill(0.0);
        for oy in 0..g.ho {
            for ox in 0..g.wo {
                let src = &rows[(j * p + oy * g.wo + ox) * k + ci * kk..][..kk];
                let win = Window::at(g, oy, ox);
                for ky in win.kys.clone().filter(|&ky| win.has_row(ky)) {
                    let run = &src[ky * g.kw + win.kxs.start..][..win.kxs.len()];
                    add_window(&mut dst[win.start(g, ky)..][..run.len()], run);
                }
            }
        }
    }
}

/// Adds `rows: [count·ho·wo, c_in·kh·kw]` (the transpose of [`col2im`]'s matrix) back into
/// images `[count, c_in, h, w]` (overwritten), one channel of one image per task.
fn row2im(g: &ConvGeom, rows: &[f32], count: usize, images: &mut [f32]) {
    let _p = pass("row2im");
    debug_assert_eq!(rows.len(), count * g.ho * g.wo * g.k());
    images.par_chunks_mut(g.h * g.w).enumerate().for_each(|(i, dst)| {
        row2im_plane(g, rows, i / g.c_in, i % g.c_in, dst);
    });
}

/// `[count, c, p]` → `[c, count·p]` (image j's plane of channel c at columns `j·p ..`).
fn to_channel_major(x: &[f32], count: usize, c: usize, p: usize, out: &mut [f32]) {
    let _p = pass("to_channel_major");
    out.par_chunks_mut(count * p).enumerate().for_each(|(ch, row)| {
        for (j, dst) in row.chunks_mut(p).enumerate() {
            dst.copy_from_slice(&x[(j * c + ch) * p..][..p]);
        }
    });
}

/// `x: [count, c, p]` as `[c, count·p]`: borrowed for one image (already that layout), else
/// copied into `buf`.
fn channel_major<'a>(x: &'a [f32], count: usize, c: usize, p: usize, buf: &'a mut Option<Scratch>) -> &'a [f32] {
    if count == 1 {
        x
    } else {
        let y = buf.insert(Scratch::new(c * count * p));
        to_channel_major(x, count, c, p, y);
        y
    }
}

/// `[c, count·p]` → `[count, c, p]`, the inverse of [`to_channel_major`].
fn to_image_major(x: &[f32], count: usize, c: usize, p: usize, out: &mut [f32]) {
    let _p = pass("to_image_major");
    out.par_chunks_mut(c * p).enumerate().for_each(|(j, img)| {
        for (ch, dst) in img.chunks_mut(p).enumerate() {
            dst.copy_from_slice(&x[ch * count * p + j * p..][..p]);
        }
    });
}

/// Adds `bias[c]` to every `[.., c, plane]` of `x: [n, c, plane]`.
fn add_bias(x: &mut [f32], bias: &[f32], plane: usize) {
    let _p = pass("add_bias");
    let c = bias.len();
    x.par_chunks_mut(plane).enumerate().for_each(|(i, p)| {
        let b = bias[i % c];
        p.iter_mut().for_each(|v| *v += b);
    });
}

/// Convolution forward: image `[n, c_in, h, w]`, weight `[c_out, c_in, kh, kw]`,
/// bias `[c_out]` → out `[n, c_out, ho, wo]`.
pub fn forward(g: &ConvGeom, image: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (k, p, img_len) = (g.k(), g.ho * g.wo, g.c_in * g.h * g.w);
    // every group writes its images' outputs in full
    let mut out = pool::take(g.n * g.c_out * p);
    if out.is_empty() {
        return out;
    }
    for_groups(group_size(g), &mut out, g.c_out * p, |start, count, o, threads| {
        let cols = count * p;
        let mut col = Scratch::new(k * cols);
        im2col(g, &image[start * img_len..][..count * img_len], count, &mut col);
        if count == 1 {
            // one image's [c_out, ho·wo] is already its slice of the output
            sgemm((g.c_out, cols, k), Mat::n(weight), Mat::n(&col), o, false, threads);
        } else {
            let mut y = Scratch::new(g.c_out * cols);
            sgemm((g.c_out, cols, k), Mat::n(weight), Mat::n(&col), &mut y, false, threads);
            to_image_major(&y, count, g.c_out, p, o);
        }
    });
    if let Some(b) = bias {
        add_bias(&mut out, b, p);
    }
    out
}

/// Convolution backward-data (= transposed-convolution forward): out-side tensor
/// `[n, c_out, ho, wo]`, weight `[c_out, c_in, kh, kw]`, optional image-side bias
/// `[c_in]` → image-side tensor `[n, c_in, h, w]`.
pub fn backward_data(g: &ConvGeom, out: &[f32], weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (k, p, plane) = (g.k(), g.ho * g.wo, g.h * g.w);
    // col2im and row2im write every plane in full
    let mut image = pool::take(g.n * g.c_in * plane);
    if image.is_empty() {
        return image;
    }
    for_groups(group_size(g), &mut image, g.c_in * plane, |start, count, img, threads| {
        let cols = count * p;
        let mut col = Scratch::new(k * cols);
        let src = &out[start * g.c_out * p..][..count * g.c_out * p];
        let mut buf = None;
        let y = channel_major(src, count, g.c_out, p, &mut buf);
        if rows_first(g) {
            sgemm((cols, k, g.c_out), Mat::t(y), Mat::n(weight), &mut col, false, threads);
            row2im(g, &col, count, img);
        } else {
            sgemm((k, cols, g.c_out), Mat::t(weight), Mat::n(y), &mut col, false, threads);
            col2im(g, &col, count, img);
        }
    });
    if let Some(b) = bias {
        add_bias(&mut image, b, plane);
    }
    image
}

/// Convolution backward-filter: image `[n, c_in, h, w]`, out-side gradient
/// `[n, c_out, ho, wo]` → weight gradient `[c_out, c_in, kh, kw]`. Groups are added
/// into the result in order.
pub fn backward_filter(g: &ConvGeom, image: &[f32], out: &[f32]) -> Vec<f32> {
    let (k, p, img_len) = (g.k(), g.ho * g.wo, g.c_in * g.h * g.w);
    let (size, dw_len) = (group_size(g), g.c_out * k);
    // one partial weight gradient per group, each group run as a "group" of one partial
    // each group's GEMM writes its partial in full
    let mut partials = pool::take(g.n.div_ceil(size) * dw_len);
    if partials.is_empty() {
        return vec![0.0; dw_len];
    }
    for_groups(1, &mut partials, dw_len, |group, _, dw, threads| {
        let start = group * size;
        let count = size.min(g.n - start);
        let cols = count * p;
        let mut rows = Scratch::new(cols * k);
        im2row(g, &image[start * img_len..][..count * img_len], count, &mut rows);
        let mut buf = None;
        let y = channel_major(&out[start * g.c_out * p..][..count * g.c_out * p], count, g.c_out, p, &mut buf);
        sgemm((g.c_out, k, cols), Mat::n(y), Mat::n(&rows), dw, false, threads);
    });
    // the groups' partial sums are added in order, whatever ran them, on this thread
    let _p = profile::pass_scope("partial_sums", || 1);
    let (total, rest) = partials.split_at_mut(dw_len);
    for part in rest.chunks(dw_len) {
        total.iter_mut().zip(part).for_each(|(t, v)| *t += v);
    }
    partials.truncate(dw_len);
    partials
}

/// Per-channel sums of `x: [n, c, plane]` → `[c]` (bias gradients), accumulated in f64.
pub fn channel_sum(x: &[f32], n: usize, c: usize, plane: usize) -> Vec<f32> {
    (0..c)
        .into_par_iter()
        .map(|ch| {
            (0..n).map(|i| x[(i * c + ch) * plane..][..plane].iter().map(|&v| v as f64).sum::<f64>()).sum::<f64>()
                as f32
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// im2row's matrix is im2col's transposed, value for value (both are copies), filled
    /// pixel by pixel and row by row, at geometries where the 4-wide fast path meets the
    /// image's edges: odd sizes, padding 0 and 2, an image narrower than the kernel (no
    /// pixel has its whole window row inside), and the generic widths.
    #[test]
    fn im2row_is_im2col_transposed() {
        let geoms = [
            // (n, c_in, h, w, kh, kw, stride, padding)
            (2, 3, 9, 7, 4, 4, 2, 1),
            (1, 2, 8, 9, 4, 4, 2, 0),
            (3, 2, 5, 3, 4, 4, 1, 2),
            (2, 3, 7, 6, 3, 4, 3, 1),
            (1, 4, 6, 11, 4, 3, 2, 1),
            (2, 2, 5, 5, 5, 5, 1, 2),
            (16, 2, 8, 8, 4, 4, 2, 1),
            (1, 17, 9, 7, 4, 4, 2, 1),
        ];
        for ((n, c_in, h, w, kh, kw, stride, padding), by_pixel) in
            geoms.into_iter().flat_map(|g| [(g, false), (g, true)])
        {
            let p = crate::shape::Conv2d::new(stride, padding);
            let g = ConvGeom::conv2d(&[n, c_in, h, w], &[3, c_in, kh, kw], None, &p).unwrap();
            let (k, cols) = (g.k(), n * g.ho * g.wo);
            let x: Vec<f32> = (0..n * c_in * h * w).map(|i| i as f32 + 1.0).collect();
            let mut col = vec![f32::NAN; k * cols];
            let mut rows = vec![f32::NAN; k * cols];
            im2col(&g, &x, n, &mut col);
            im2row_in(&g, &x, n, &mut rows, by_pixel);
            for r in 0..k {
                for c in 0..cols {
                    let (a, b) = (col[r * cols + c], rows[c * k + r]);
                    assert!(a == b, "{g:?}: row {r} column {c}: im2col {a}, im2row {b} (by pixel: {by_pixel})");
                }
            }
        }
    }

    /// row2im and col2im add the same unrolled matrix back, one from each layout; the sums
    /// run in other orders, so they agree to rounding.
    #[test]
    fn row2im_matches_col2im_at_awkward_geometries() {
        let geoms = [
            // (n, c_in, h, w, c_out, k, stride, padding)
            (2, 13, 9, 7, 19, 4, 2, 1),
            (1, 5, 9, 11, 7, 3, 2, 0),
            (2, 3, 11, 13, 6, 5, 3, 2),
            (3, 6, 1, 1, 9, 1, 1, 0),
            (16, 8, 8, 8, 4, 4, 2, 1),
            (2, 3, 7, 5, 5, 3, 1, 1),
        ];
        for (n, c_in, h, w, c_out, k, stride, padding) in geoms {
            let p = crate::shape::Conv2d::new(stride, padding);
            let g = ConvGeom::conv2d(&[n, c_in, h, w], &[c_out, c_in, k, k], None, &p).unwrap();
            let (kk, cols) = (g.k(), n * g.ho * g.wo);
            let col: Vec<f32> = (0..kk * cols).map(|i| ((i * 7919) % 1013) as f32 / 1013.0 - 0.5).collect();
            let mut rows = vec![0.0f32; kk * cols];
            for r in 0..kk {
                for c in 0..cols {
                    rows[c * kk + r] = col[r * cols + c];
                }
            }
            let mut a = vec![0.0f32; n * c_in * h * w];
            let mut b = vec![1.0f32; n * c_in * h * w];
            col2im(&g, &col, n, &mut a);
            row2im(&g, &rows, n, &mut b);
            // each element within its bound, asked so that NaN or ±inf on either side fails
            let bad = a.iter().zip(&b).position(|(x, y)| {
                let within = x.is_finite() && y.is_finite() && (x - y).abs() <= 1e-6 + 1e-5 * x.abs();
                !within
            });
            if let Some(at) = bad {
                panic!("{g:?}: element {at}: col2im {} row2im {} (atol 1e-6 + rtol 1e-5)", a[at], b[at]);
            }
        }
    }
}
