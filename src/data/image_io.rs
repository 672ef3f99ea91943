//! Writing frames and grids as PNG through the `image` crate.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Saves one frame `[C, H, W]` (C = 1 or 3) of 0–255 values as an 8-bit PNG.
pub fn save_png(path: &Path, chw: &[f32], c: usize, h: usize, w: usize) -> Result<()> {
    save_png_scaled(path, chw, c, h, w, 1)
}

/// [`save_png`] with every pixel drawn as a `scale × scale` block (nearest neighbour), so
/// that 64×32 frames are big enough to see.
pub fn save_png_scaled(path: &Path, chw: &[f32], c: usize, h: usize, w: usize, scale: u32) -> Result<()> {
    let px = |v: f32| v.round().clamp(0.0, 255.0) as u8;
    let plane = h * w;
    let (sw, sh) = (w as u32 * scale, h as u32 * scale);
    let nearest = image::imageops::FilterType::Nearest;
    let res = if c == 1 {
        let img = image::GrayImage::from_raw(w as u32, h as u32, chw[..plane].iter().map(|&v| px(v)).collect())
            .expect("buffer size matches");
        image::DynamicImage::from(image::imageops::resize(&img, sw, sh, nearest))
    } else {
        let data = (0..plane).flat_map(|p| (0..3).map(move |k| px(chw[k * plane + p]))).collect();
        let img = image::RgbImage::from_raw(w as u32, h as u32, data).expect("buffer size matches");
        image::DynamicImage::from(image::imageops::resize(&img, sw, sh, nearest))
    };
    write_png(path, &res)
}

/// Writes `img` as PNG to `path` whole: encoded in memory, then put in place through a temp
/// file beside it (`crate::output::atomic::replace`), so a reader never sees half a frame.
pub fn write_png(path: &Path, img: &image::DynamicImage) -> Result<()> {
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| Error::File { path: path.display().to_string(), msg: format!("cannot encode PNG: {e}") })?;
    crate::output::atomic::replace(path, bytes.get_ref())
}

/// Maps model outputs in [−1, 1] to 0–255 (`round((y + 1)/2·255)`).
pub fn from_unit(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&y| ((y + 1.0) / 2.0 * 255.0).round().clamp(0.0, 255.0)).collect()
}

/// Maps 8-bit values to the model's [−1, 1] (`v/255·2 − 1`).
pub fn to_unit(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| x / 255.0 * 2.0 - 1.0).collect()
}

/// Tiles images side by side: `columns[j]` holds `rows` images `[rows, c, h, w]` (any
/// value range); image i of column j goes to row i, column j. Returns `[c, rows·h, cols·w]`.
pub fn grid(columns: &[&[f32]], rows: usize, c: usize, h: usize, w: usize) -> Vec<f32> {
    let (gh, gw) = (rows * h, columns.len() * w);
    let mut out = vec![0.0f32; c * gh * gw];
    for (col, px) in columns.iter().enumerate() {
        for i in 0..rows.min(px.len() / (c * h * w)) {
            for ch in 0..c {
                for y in 0..h {
                    let src = &px[((i * c + ch) * h + y) * w..][..w];
                    out[(ch * gh + i * h + y) * gw + col * w..][..w].copy_from_slice(src);
                }
            }
        }
    }
    out
}

/// The PNG each of `names` is written to in `dir` (its folders kept, the extension made
/// `.png`); names that would write one file twice (`a.jpg` and `a.png`) are an error naming both.
pub fn png_paths(dir: &Path, names: &[String]) -> Result<Vec<PathBuf>> {
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(Path::new(n).with_extension("png"))).collect();
    let mut seen = std::collections::HashMap::new();
    for (p, n) in paths.iter().zip(names) {
        if let Some(first) = seen.insert(p.clone(), n) {
            return Err(Error::Invalid(format!(
                "{first} and {n} would both be written as {}; rename one of them",
                p.display()
            )));
        }
    }
    Ok(paths)
}

/// Writes frames `values: [N, C, H, W]` in [−1, 1] as one PNG each, frame i to `paths[i]`
/// (from [`png_paths`], which refuses names that would write one file twice), creating their
/// folders.
pub fn save_frames(paths: &[PathBuf], values: &[f32], [c, h, w]: [usize; 3]) -> Result<()> {
    let len = c * h * w;
    if values.len() != paths.len() * len {
        return Err(Error::Invalid(format!("{} values for {} frames of {c}×{h}×{w}", values.len(), paths.len())));
    }
    for (i, png) in paths.iter().enumerate() {
        if let Some(parent) = png.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| Error::File { path: parent.display().to_string(), msg: format!("cannot create: {e}") })?;
        }
        save_png(png, &from_unit(&values[i * len..][..len]), c, h, w)?;
    }
    Ok(())
}
