//! PNG figures without system fonts (and the one XY chart every figure
//! of lines or dots against linear axes is drawn with): plotters draws into an RGB buffer
//! with its `ab_glyph` text (the font is egui's own Ubuntu Light, from
//! `epaint_default_fonts`, registered once as "sans-serif"), and the
//! buffer is encoded with the `png` crate. So plotters needs neither
//! fontconfig (font-kit) nor a second `image` crate.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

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

/// How a [`Series`] is drawn.
pub enum Style {
    /// A line through the points in their order, 2 px wide.
    Line,
    /// Filled circles of this radius (pixels).
    Dots(u32),
}

/// One labelled set of points on an [`xy_chart`].
pub struct Series {
    /// Its legend entry; empty for none (e.g. a fit's second branch).
    pub label: String,
    /// (x, y) in the axes' units; non-finite points are left out.
    pub points: Vec<(f64, f64)>,
    /// Colour of its line or dots, also in the legend.
    pub color: RGBColor,
    /// Line or dots.
    pub style: Style,
}

/// The finite points' extent: (x0, x1, y0, y1), None for no spread in x.
fn bounds(series: &[Series]) -> Option<(f64, f64, f64, f64)> {
    let mut b = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in series.iter().flat_map(|s| s.points.iter().copied()) {
        if x.is_finite() && y.is_finite() {
            b = (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y));
        }
    }
    (b.0 < b.1).then_some(b)
}

/// A PNG of `series` against linear axes, with a caption and a legend at
/// `legend`: `(title, x_desc, y_desc)`. Non-finite points are left out.
pub fn xy_chart(
    path: &Path,
    size: (u32, u32),
    (title, x_desc, y_desc): (&str, &str, &str),
    series: &[Series],
    legend: SeriesLabelPosition,
) -> Result<PathBuf, String> {
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let (x0, x1, y0, y1) = bounds(series).ok_or("no samples to plot")?;
    let pad = ((y1 - y0) * 0.08).max(1e-9);
    let mut canvas = PngCanvas::new(path, size);
    {
        let root = canvas.root();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(72)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|x| e(&x))?;
        c.configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(|x| e(&x))?;
        for s in series {
            let color = s.color;
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|p| p.0.is_finite() && p.1.is_finite());
            let anno = match s.style {
                Style::Line => c
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                    .map_err(|x| e(&x))?,
                Style::Dots(r) => c
                    .draw_series(pts.map(|p| Circle::new(p, r, color.filled())))
                    .map_err(|x| e(&x))?,
            };
            // An unlabelled series (a second branch of a fit) has no legend entry.
            if !s.label.is_empty() {
                anno.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(2))
                });
            }
        }
        c.configure_series_labels()
            .position(legend)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
    }
    canvas.save()
}

#[cfg(test)]
mod tests {
    use super::*;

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
