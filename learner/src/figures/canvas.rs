//! A tiny raster canvas: lines, dots, rectangles and 8x8 bitmap text, saved as PNG.
//! Enough for strata's figures without a font stack or a plotting framework.

use std::path::{Path, PathBuf};

pub type Rgb = [u8; 3];
/// Canvas coordinates, in pixels.
pub type Point = (f64, f64);
pub const BLACK: Rgb = [0, 0, 0];
pub const WHITE: Rgb = [255, 255, 255];
pub const GREY: Rgb = [170, 170, 170];
pub const LIGHT: Rgb = [235, 235, 235];

#[derive(Debug, thiserror::Error)]
pub enum CanvasError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
}

pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<Rgb>,
}

impl Canvas {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![WHITE; width * height],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: Rgb, alpha: f32) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let p = &mut self.pixels[y as usize * self.width + x as usize];
        for k in 0..3 {
            p[k] = (p[k] as f32 * (1.0 - alpha) + c[k] as f32 * alpha).round() as u8;
        }
    }

    pub fn dot(&mut self, cx: f64, cy: f64, radius: f64, c: Rgb, alpha: f32) {
        let r = radius.ceil() as i64 + 1;
        let (ix, iy) = (cx.round() as i64, cy.round() as i64);
        for y in iy - r..=iy + r {
            for x in ix - r..=ix + r {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                let cover = (radius + 0.5 - d).clamp(0.0, 1.0) as f32;
                if cover > 0.0 {
                    self.blend(x, y, c, alpha * cover);
                }
            }
        }
    }

    /// A line from `(x0, y0)` to `(x1, y1)`, `width` pixels wide.
    pub fn line(&mut self, (x0, y0): Point, (x1, y1): Point, width: f64, c: Rgb, alpha: f32) {
        let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
        let n = (len * 2.0).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.dot(
                x0 + t * (x1 - x0),
                y0 + t * (y1 - y0),
                width / 2.0,
                c,
                alpha,
            );
        }
    }

    pub fn fill(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        for y in y0.min(y1).floor() as i64..y0.max(y1).ceil() as i64 {
            for x in x0.min(x1).floor() as i64..x0.max(x1).ceil() as i64 {
                self.blend(x, y, c, 1.0);
            }
        }
    }

    pub fn frame(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        self.line((x0, y0), (x1, y0), 1.0, c, 1.0);
        self.line((x1, y0), (x1, y1), 1.0, c, 1.0);
        self.line((x1, y1), (x0, y1), 1.0, c, 1.0);
        self.line((x0, y1), (x0, y0), 1.0, c, 1.0);
    }

    /// Text with its top-left corner at (x, y); each glyph is 8x8 pixels times `scale`.
    pub fn text(&mut self, x: f64, y: f64, s: &str, scale: usize, c: Rgb) {
        for (i, ch) in s.chars().enumerate() {
            let Some(glyph) = font8x8::legacy::BASIC_LEGACY.get(ch as usize) else {
                continue;
            };
            let gx = x as i64 + (i * 8 * scale) as i64;
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits >> col & 1 == 1 {
                        for dy in 0..scale {
                            for dx in 0..scale {
                                self.blend(
                                    gx + (col * scale + dx) as i64,
                                    y as i64 + (row * scale + dy) as i64,
                                    c,
                                    1.0,
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    pub fn text_width(s: &str, scale: usize) -> f64 {
        (s.chars().count() * 8 * scale) as f64
    }

    pub fn save(&self, path: &Path) -> Result<(), CanvasError> {
        let at = || path.to_path_buf();
        let file =
            std::fs::File::create(path).map_err(|source| CanvasError::Io { path: at(), source })?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let png = |source| CanvasError::Png { path: at(), source };
        let mut w = enc.write_header().map_err(png)?;
        let data: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        w.write_image_data(&data).map_err(png)
    }
}

/// A rectangle of the canvas showing data coordinates `[x0, x1] x [y0, y1]` (y up).
#[derive(Clone, Copy)]
pub struct Panel {
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
    pub x: (f64, f64),
    pub y: (f64, f64),
}

impl Panel {
    /// The largest panel inside the box with equal scales on both axes.
    pub fn equal(
        left: f64,
        top: f64,
        width: f64,
        height: f64,
        x: (f64, f64),
        y: (f64, f64),
    ) -> Self {
        let scale = (width / (x.1 - x.0)).min(height / (y.1 - y.0));
        let (w, h) = (scale * (x.1 - x.0), scale * (y.1 - y.0));
        Self {
            left: left + (width - w) / 2.0,
            top: top + (height - h) / 2.0,
            width: w,
            height: h,
            x,
            y,
        }
    }

    pub fn px(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.left + (x - self.x.0) / (self.x.1 - self.x.0) * self.width,
            self.top + (self.y.1 - y) / (self.y.1 - self.y.0) * self.height,
        )
    }

    /// Frame, a title above and the axis ranges at the corners.
    pub fn axes(&self, c: &mut Canvas, title: &str) {
        c.frame(
            self.left,
            self.top,
            self.left + self.width,
            self.top + self.height,
            BLACK,
        );
        c.text(self.left, self.top - 20.0, title, 2, BLACK);
        let (lx, hx, ly, hy) = (fmt(self.x.0), fmt(self.x.1), fmt(self.y.0), fmt(self.y.1));
        let bottom = self.top + self.height + 4.0;
        c.text(self.left, bottom, &lx, 1, BLACK);
        c.text(
            self.left + self.width - Canvas::text_width(&hx, 1),
            bottom,
            &hx,
            1,
            BLACK,
        );
        c.text(
            self.left - Canvas::text_width(&ly, 1) - 4.0,
            self.top + self.height - 8.0,
            &ly,
            1,
            BLACK,
        );
        c.text(
            self.left - Canvas::text_width(&hy, 1) - 4.0,
            self.top,
            &hy,
            1,
            BLACK,
        );
    }
}

pub fn fmt(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1000.0 || v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{:.2}", v)
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    }
}

/// A colour from a hue in [0, 1), full saturation, value `v`.
pub fn hue(h: f64, v: f64) -> Rgb {
    let h = (h.rem_euclid(1.0)) * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as usize {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    [
        (r * v * 255.0) as u8,
        (g * v * 255.0) as u8,
        (b * v * 255.0) as u8,
    ]
}

/// Blue (-1) - white (0) - red (+1).
pub fn diverging(v: f64) -> Rgb {
    let t = v.clamp(-1.0, 1.0);
    if t < 0.0 {
        let a = -t;
        [
            (255.0 * (1.0 - a * 0.8)) as u8,
            (255.0 * (1.0 - a * 0.6)) as u8,
            255,
        ]
    } else {
        [
            255,
            (255.0 * (1.0 - t * 0.6)) as u8,
            (255.0 * (1.0 - t * 0.8)) as u8,
        ]
    }
}
