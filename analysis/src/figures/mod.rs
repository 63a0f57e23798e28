//! PNG figures drawn with plotters' bitmap backend.
//!
//! Text is rasterised by `ab_glyph` from DejaVu Sans, embedded in the binary
//! (`assets/DejaVuSans.ttf`, licence beside it), so figures render the same on a bare
//! machine without fontconfig or freetype. Pixels are drawn into a buffer and written with
//! the `png` crate, which keeps plotters' `image` dependency out of the build.
//!
//! # Layout
//! - `mod.rs`: font registration, the render-to-PNG wrapper, colours.
//! - `lines.rs`: panels of learning curves with shaded 95 % CI bands.
//! - `heatmap.rs`: Q(s, π(s)) over the (θ, θ̇) grid, one panel per δt, shared colour bar.
//! - `chain.rs`: the gridworld value-propagation chain.

pub(crate) mod chain;
pub(crate) mod heatmap;
pub(crate) mod lines;

use std::io::BufWriter;
use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::error::{AnalysisError, Result};

/// The font family every text style names.
pub(crate) const FONT: &str = "sans-serif";

static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Registers the embedded font once; plotters' ab_glyph backend draws no text without it.
fn register_font() {
    REGISTER.call_once(|| {
        // The embedded file is fixed at build time and parsed by a test, so a failure here
        // would be a broken build, and text would be missing rather than the figure.
        if plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_err() {
            tracing::error!("embedded font failed to parse; figures will have no text");
        }
    });
}

/// What a drawing closure returns; plotters' errors are turned into text at the boundary.
pub(crate) type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// The drawing surface handed to figure code.
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Draws `size` pixels with `draw` on a white background and writes them to `path` as PNG.
pub(crate) fn render(path: &Path, size: (u32, u32), draw: impl FnOnce(&Area<'_>) -> DrawResult) -> Result<()> {
    register_font();
    let (w, h) = size;
    let mut pixels = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        let drawn = root.fill(&WHITE).map_err(|e| e.into()).and_then(|()| draw(&root)).and_then(|()| {
            root.present()?;
            Ok(())
        });
        drawn.map_err(|e| AnalysisError::Draw { path: path.to_path_buf(), message: e.to_string() })?;
    }
    write_png(path, size, &pixels)
}

fn write_png(path: &Path, (w, h): (u32, u32), rgb: &[u8]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| AnalysisError::io("creating", path, e))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let png_error = |source| AnalysisError::Png { path: path.to_path_buf(), source };
    let mut writer = encoder.write_header().map_err(png_error)?;
    writer.write_image_data(rgb).map_err(png_error)?;
    writer.finish().map_err(png_error)
}

/// Colour of a method: fixed for the paper's methods so figures agree with each other.
pub(crate) fn method_colour(method: &str, index: usize) -> RGBColor {
    match method {
        "naive" => RGBColor(214, 39, 40),
        "adaptive" => RGBColor(31, 119, 180),
        "max_n" => RGBColor(44, 160, 44),
        "individual" => RGBColor(255, 127, 14),
        _ => series_colour(index + 4),
    }
}

/// The `index`-th colour of a categorical palette (matplotlib's tab10).
pub(crate) fn series_colour(index: usize) -> RGBColor {
    const TAB10: [(u8, u8, u8); 10] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ];
    let (r, g, b) = TAB10[index % TAB10.len()];
    RGBColor(r, g, b)
}

/// Rows and columns for `n` panels: one row up to three, then two or three columns.
pub(crate) fn grid_for(n: usize) -> (usize, usize) {
    match n {
        0 | 1 => (1, 1),
        2 | 3 => (1, n),
        4 => (2, 2),
        _ => (n.div_ceil(3), 3),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_font_parses() {
        assert!(plotters::style::register_font("test-font", FontStyle::Normal, FONT_BYTES).is_ok());
    }

    #[test]
    fn renders_a_valid_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.png");
        render(&path, (120, 80), |root| {
            root.draw(&Text::new("δt θ̇ ±", (10, 10), (FONT, 20)))?;
            Ok(())
        })
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // Text must have left non-white pixels: the font really drew.
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        assert!(buf.iter().any(|&b| b < 128));
    }
}
