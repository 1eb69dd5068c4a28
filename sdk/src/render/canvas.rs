//! A small RGB picture with the drawing operations the map pictures need.
//!
//! Coordinates are pixels, `x` to the right and `y` down from the top-left corner, as `i64`
//! so shapes may start off the picture: everything is clipped, nothing panics.

use std::path::Path;

use super::font;
use super::png_file;
use crate::error::Result;

/// An 8-bit RGB picture, row-major from the top row.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Canvas {
    width: usize,
    height: usize,
    /// `[height, width, 3]`.
    pixels: Vec<u8>,
}

impl Canvas {
    /// A `width` x `height` picture filled with `background`.
    pub fn new(width: usize, height: usize, background: [u8; 3]) -> Canvas {
        let mut pixels = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            pixels.extend_from_slice(&background);
        }
        Canvas { width, height, pixels }
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The pixels, `[height, width, 3]` RGB, row-major from the top row.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        if x >= 0 && y >= 0 && (x as u64) < self.width as u64 && (y as u64) < self.height as u64 {
            Some((y as usize * self.width + x as usize) * 3)
        } else {
            None
        }
    }

    /// The colour at (x, y), or `None` off the picture.
    pub fn get(&self, x: i64, y: i64) -> Option<[u8; 3]> {
        let i = self.index(x, y)?;
        let p = self.pixels.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }

    /// Sets the pixel at (x, y); off the picture it does nothing.
    pub fn set(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if let Some(i) = self.index(x, y) {
            if let Some(p) = self.pixels.get_mut(i..i + 3) {
                p.copy_from_slice(&rgb);
            }
        }
    }

    /// Mixes `rgb` into the pixel at (x, y) with opacity `alpha` in [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, rgb: [u8; 3], alpha: f32) {
        if let Some(old) = self.get(x, y) {
            self.set(x, y, super::palette::mix(old, rgb, alpha));
        }
    }

    /// Fills the `w` x `h` rectangle whose top-left corner is (x, y).
    pub fn fill_rect(&mut self, x: i64, y: i64, w: usize, h: usize, rgb: [u8; 3]) {
        let x0 = x.max(0);
        let y0 = y.max(0);
        let x1 = x.saturating_add(w as i64).min(self.width as i64);
        let y1 = y.saturating_add(h as i64).min(self.height as i64);
        for yy in y0..y1 {
            for xx in x0..x1 {
                self.set(xx, yy, rgb);
            }
        }
    }

    /// Draws the 1-pixel outline of the `w` x `h` rectangle whose top-left corner is (x, y).
    pub fn stroke_rect(&mut self, x: i64, y: i64, w: usize, h: usize, rgb: [u8; 3]) {
        if w == 0 || h == 0 {
            return;
        }
        let (x1, y1) = (x + w as i64 - 1, y + h as i64 - 1);
        self.draw_line(x, y, x1, y, rgb);
        self.draw_line(x, y1, x1, y1, rgb);
        self.draw_line(x, y, x, y1, rgb);
        self.draw_line(x1, y, x1, y1, rgb);
    }

    /// Draws a 1-pixel line from (x0, y0) to (x1, y1), both ends included (Bresenham).
    pub fn draw_line(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, rgb: [u8; 3]) {
        // Clip absurd coordinates to a box around the picture so the walk stays short.
        let lim = 4 * (self.width.max(self.height) as i64 + 16);
        if [x0, y0, x1, y1].iter().any(|v| v.abs() > lim) {
            if let Some((a, b, c, d)) = clip_segment(x0, y0, x1, y1, self.width as i64, self.height as i64) {
                return self.draw_line(a, b, c, d, rgb);
            }
            return;
        }
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, rgb);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Draws `text` with the built-in 5 x 7 font, top-left corner at (x, y), each font pixel
    /// a `scale` x `scale` block (scale 0 counts as 1). `\n` starts a new line. Returns the
    /// x just past the widest line.
    pub fn draw_text(&mut self, x: i64, y: i64, text: &str, rgb: [u8; 3], scale: usize) -> i64 {
        let s = scale.max(1);
        for (line_no, line) in text.lines().enumerate() {
            let top = y + (line_no * font::LINE_HEIGHT * s) as i64;
            for (i, ch) in line.chars().enumerate() {
                let left = x + (i * font::ADVANCE * s) as i64;
                for gy in 0..font::GLYPH_HEIGHT {
                    for gx in 0..font::GLYPH_WIDTH {
                        if font::pixel(ch, gx, gy) {
                            self.fill_rect(left + (gx * s) as i64, top + (gy * s) as i64, s, s, rgb);
                        }
                    }
                }
            }
        }
        x + font::text_width(text, s) as i64
    }

    /// Copies `src` onto this picture with its top-left corner at (x, y), clipped.
    pub fn blit(&mut self, src: &Canvas, x: i64, y: i64) {
        for sy in 0..src.height {
            for sx in 0..src.width {
                if let Some(rgb) = src.get(sx as i64, sy as i64) {
                    self.set(x + sx as i64, y + sy as i64, rgb);
                }
            }
        }
    }

    /// Writes the picture as an 8-bit RGB PNG. The file appears complete or not at all
    /// (written to a temporary file in the same folder, then renamed).
    ///
    /// # Errors
    /// [`crate::Error::Io`] naming the file; [`crate::Error::InvalidArgument`] for an empty picture.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        png_file::write_png(path.as_ref(), self.width, self.height, png::ColorType::Rgb, &self.pixels)
    }

    /// Reads an 8-bit RGB PNG (as written by [`Canvas::save_png`]).
    ///
    /// # Errors
    /// [`crate::Error::Io`], or [`crate::Error::Format`] for a PNG that is not 8-bit RGB.
    pub fn load_png(path: impl AsRef<Path>) -> Result<Canvas> {
        let path = path.as_ref();
        let (width, height, colour, pixels) = png_file::read_png(path)?;
        if colour != png::ColorType::Rgb {
            return Err(crate::Error::format(path, format!("colour type: expected RGB, found {colour:?}")));
        }
        Ok(Canvas { width, height, pixels })
    }
}

/// Cohen-Sutherland-style clip of a segment to a margin around [0, w) x [0, h), in floats.
fn clip_segment(x0: i64, y0: i64, x1: i64, y1: i64, w: i64, h: i64) -> Option<(i64, i64, i64, i64)> {
    let (xmin, ymin, xmax, ymax) = (-1.0, -1.0, w as f64, h as f64);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let (ax, ay) = (x0 as f64, y0 as f64);
    let (dx, dy) = (x1 as f64 - ax, y1 as f64 - ay);
    for (p, q) in [(-dx, ax - xmin), (dx, xmax - ax), (-dy, ay - ymin), (dy, ymax - ay)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    Some((
        (ax + t0 * dx).round() as i64,
        (ay + t0 * dy).round() as i64,
        (ax + t1 * dx).round() as i64,
        (ay + t1 * dy).round() as i64,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: [u8; 3] = [255, 0, 0];

    #[test]
    fn set_get_and_clipping() {
        let mut c = Canvas::new(4, 3, [1, 2, 3]);
        assert_eq!(c.pixels().len(), 36);
        c.set(3, 2, RED);
        c.set(-1, 0, RED);
        c.set(4, 0, RED);
        assert_eq!(c.get(3, 2), Some(RED));
        assert_eq!(c.get(0, 0), Some([1, 2, 3]));
        assert_eq!(c.get(4, 0), None);
        assert_eq!(c.pixels().iter().filter(|&&v| v == 255).count(), 1);
        c.fill_rect(-10, -10, 11, 12, RED); // covers (0, 0) and (0, 1)
        assert_eq!(c.get(0, 1), Some(RED));
        assert_eq!(c.get(1, 0), Some([1, 2, 3]));
    }

    #[test]
    fn lines_are_continuous_and_clipped() {
        let mut c = Canvas::new(10, 10, [0; 3]);
        c.draw_line(0, 0, 9, 4, RED);
        for x in 0..10 {
            assert_eq!((0..10).filter(|&y| c.get(x, y) == Some(RED)).count(), 1, "column {x}");
        }
        assert_eq!(c.get(0, 0), Some(RED));
        assert_eq!(c.get(9, 4), Some(RED));
        let mut c = Canvas::new(10, 10, [0; 3]);
        c.draw_line(-1_000_000_000, 5, 1_000_000_000, 5, RED);
        assert!((0..10).all(|x| c.get(x, 5) == Some(RED)));
    }

    #[test]
    fn text_draws_glyph_pixels() {
        let mut c = Canvas::new(20, 10, [0; 3]);
        let end = c.draw_text(1, 1, "L", RED, 1);
        assert_eq!(end, 6);
        assert!((1..8).all(|y| c.get(1, y) == Some(RED)));
        assert!((1..6).all(|x| c.get(x, 7) == Some(RED)));
        assert_eq!(c.get(5, 1), Some([0; 3]));
        let mut big = Canvas::new(20, 20, [0; 3]);
        big.draw_text(0, 0, "L", RED, 2);
        assert!(big.get(1, 13) == Some(RED) && big.get(9, 13) == Some(RED) && big.get(10, 13) != Some(RED));
    }

    #[test]
    fn blit_and_png_round_trip() {
        let mut a = Canvas::new(5, 4, [0; 3]);
        let mut b = Canvas::new(2, 2, RED);
        b.set(1, 1, [0, 255, 0]);
        a.blit(&b, 4, 3);
        assert_eq!(a.get(4, 3), Some(RED));
        a.blit(&b, -1, -1);
        assert_eq!(a.get(0, 0), Some([0, 255, 0]));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        a.save_png(&path).unwrap();
        assert_eq!(Canvas::load_png(&path).unwrap(), a);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "temporary file left behind: {names:?}");
        let e = a.save_png(dir.path().join("missing/a.png")).unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Io);
        assert!(Canvas::new(0, 3, [0; 3]).save_png(dir.path().join("e.png")).is_err());
    }
}
