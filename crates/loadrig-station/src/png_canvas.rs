//! PNG figures without system fonts: plotters draws into an RGB buffer
//! with its `ab_glyph` text (the font is egui's own Ubuntu Light, from
//! `epaint_default_fonts`, registered once as "sans-serif"), and the
//! buffer is encoded with the `png` crate. So plotters needs neither
//! fontconfig (font-kit) nor a second `image` crate.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::{BitMapBackend, DrawingArea, IntoDrawingArea};

/// A figure being drawn, written to `path` by [`PngCanvas::save`].
pub struct PngCanvas {
    path: PathBuf,
    size: (u32, u32),
    rgb: Vec<u8>,
}

fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for style in [
            plotters::style::FontStyle::Normal,
            plotters::style::FontStyle::Bold,
        ] {
            // The font is compiled in and known to parse; a failure would
            // only mean text is left out of the figures.
            if plotters::style::register_font(
                "sans-serif",
                style,
                epaint_default_fonts::UBUNTU_LIGHT,
            )
            .is_err()
            {
                tracing::warn!("the plot font did not register: figures will have no text");
            }
        }
    });
}

impl PngCanvas {
    /// A white-to-be canvas of `size` pixels (width, height).
    pub fn new(path: &Path, size: (u32, u32)) -> Self {
        register_fonts();
        Self {
            path: path.to_path_buf(),
            size,
            rgb: vec![255; size.0 as usize * size.1 as usize * 3],
        }
    }

    /// The drawing area (borrow it for the drawing, then [`save`](Self::save)).
    pub fn root(&mut self) -> DrawingArea<BitMapBackend<'_>, Shift> {
        BitMapBackend::with_buffer(&mut self.rgb, self.size).into_drawing_area()
    }

    /// Encode the drawing as an 8-bit RGB PNG at the canvas's path.
    pub fn save(self) -> Result<PathBuf, String> {
        let file = std::fs::File::create(&self.path)
            .map_err(|e| format!("cannot create {}: {e}", self.path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.size.0, self.size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc
            .write_header()
            .map_err(|e| format!("cannot write {}: {e}", self.path.display()))?;
        writer
            .write_image_data(&self.rgb)
            .map_err(|e| format!("cannot write {}: {e}", self.path.display()))?;
        writer
            .finish()
            .map_err(|e| format!("cannot write {}: {e}", self.path.display()))?;
        Ok(self.path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    #[test]
    fn a_figure_with_text_is_a_png_with_dark_pixels_where_the_text_is() {
        let dir = std::env::temp_dir().join(format!("loadrig-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("t.png");
        let mut canvas = PngCanvas::new(&path, (200, 60));
        {
            let root = canvas.root();
            root.fill(&WHITE).expect("fill");
            root.draw(&Text::new("Torque", (10, 10), ("sans-serif", 30)))
                .expect("text");
            root.present().expect("present");
        }
        let dark = canvas.rgb.iter().filter(|&&v| v < 128).count();
        assert!(dark > 100, "the text drew {dark} dark channel values");
        let written = canvas.save().expect("saved");
        let bytes = std::fs::read(&written).expect("read");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
