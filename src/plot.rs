//! Drawing figures with plotters into a pixel buffer, written as PNG with the
//! `image` crate. Text uses a font embedded in the binary (epaint's Ubuntu
//! Light), so no system font is needed.

use crate::error::{Error, Result};
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // the font bytes are a crate constant: failing to parse them is a build defect
        plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
            .unwrap_or_else(|_| panic!("embedded font does not parse"));
    });
}

pub(crate) fn draw_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::File { path: path.display().to_string(), msg: format!("drawing: {e}") }
}

/// Renders with `draw` onto a `w × h` RGB canvas and writes it as PNG to `path`.
pub fn render(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(DrawingArea<BitMapBackend, plotters::coord::Shift>) -> std::result::Result<(), String>,
) -> Result<()> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(root).map_err(|e| draw_err(path, e))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| draw_err(path, "buffer size"))?;
    img.save(path).map_err(|e| Error::File { path: path.display().to_string(), msg: format!("writing PNG: {e}") })
}
