//! Pictures of ground truth for people to look at: map labels and LiDAR points seen from
//! above, with a legend, written as PNG.
//!
//! Orientation: ego x (forward) points right, ego y (left) points up; the ego origin is drawn
//! as a white cross. (A shared render canvas in the SDK can replace this module later.)

use std::io::BufWriter;
use std::path::Path;

use lidar2map::points::Point;
use lidar2map::{Error, GridSpec, Result};

use super::rasterize::{MapClass, MapLabels};

/// Colour of each map class (divider, pedestrian crossing, boundary).
pub const CLASS_COLOURS: [[u8; 3]; 3] = [[255, 190, 0], [40, 160, 255], [240, 50, 50]];
/// Colour of vehicle cells.
pub const VEHICLE_COLOUR: [u8; 3] = [60, 220, 90];

/// An RGB picture.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major RGB8.
    pub rgb: Vec<u8>,
}

impl Picture {
    /// A picture filled with one colour.
    pub fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        Picture { width, height, rgb: fill.iter().copied().cycle().take(width * height * 3).collect() }
    }

    /// Sets a pixel (ignored outside).
    pub fn put(&mut self, x: usize, y: usize, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Fills a rectangle (clipped).
    pub fn fill_rect(&mut self, x: usize, y: usize, w: usize, h: usize, c: [u8; 3]) {
        for yy in y..(y + h).min(self.height) {
            for xx in x..(x + w).min(self.width) {
                self.put(xx, yy, c);
            }
        }
    }

    /// Writes text in a 5 x 7 pixel font scaled by `scale` (unknown characters are blank).
    pub fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let rows = glyph(ch.to_ascii_uppercase());
            for (ry, bits) in rows.iter().enumerate() {
                for rx in 0..5 {
                    if bits & (0x10 >> rx) != 0 {
                        self.fill_rect(x + (k * 6 + rx) * scale, y + ry * scale, scale, scale, c);
                    }
                }
            }
        }
    }

    /// Writes the picture as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.width as u32, self.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| Error::format(path, format!("PNG header: {e}")))?;
        w.write_image_data(&self.rgb).map_err(|e| Error::format(path, format!("PNG data: {e}")))?;
        w.finish().map_err(|e| Error::format(path, format!("PNG finish: {e}")))
    }
}

/// The 5 x 7 glyph of a character: seven rows, five bits each (MSB left).
fn glyph(c: char) -> [u8; 7] {
    match c {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        'x' | '*' => [0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00],
        _ => [0; 7],
    }
}

/// What to draw in a BEV picture.
#[derive(Clone, Copy, Debug)]
pub struct BevLayers<'a> {
    /// The grid all layers live on.
    pub grid: &'a GridSpec,
    /// Map labels (drawn over the points).
    pub map: Option<&'a MapLabels>,
    /// Vehicle cells, `[rows, cols]` 0/1 (drawn under the map).
    pub vehicles: Option<&'a [u8]>,
    /// LiDAR points in the ego frame (grey by intensity).
    pub points_in_ego: &'a [Point],
    /// A title line above the legend.
    pub title: &'a str,
}

/// Renders the layers at `scale` pixels per cell, with a legend strip below.
pub fn render_bev(layers: &BevLayers<'_>, scale: usize) -> Picture {
    let grid = layers.grid;
    let scale = scale.max(1);
    let (rows, cols) = (grid.rows(), grid.cols());
    let legend_h = 44;
    let (w, h) = (cols * scale, rows * scale + legend_h);
    let mut pic = Picture::new(w, h, [18, 18, 22]);
    // Image row of a grid row: y up.
    let cell = |pic: &mut Picture, r: usize, c: usize, colour: [u8; 3]| {
        pic.fill_rect(c * scale, (rows - 1 - r) * scale, scale, scale, colour);
    };
    for p in layers.points_in_ego {
        if let Some((r, c)) = grid.cell_of(p.x_m, p.y_m, p.z_m) {
            let g = (90.0 + p.intensity.clamp(0.0, 0.4) * 400.0) as u8;
            cell(&mut pic, r, c, [g, g, g]);
        }
    }
    if let Some(v) = layers.vehicles {
        for (i, _) in v.iter().enumerate().filter(|(_, &m)| m != 0) {
            cell(&mut pic, i / cols, i % cols, VEHICLE_COLOUR);
        }
    }
    if let Some(m) = layers.map {
        for (i, &l) in m.labels.iter().enumerate() {
            if (1..=3).contains(&l) {
                cell(&mut pic, i / cols, i % cols, CLASS_COLOURS[usize::from(l) - 1]);
            }
        }
    }
    // The ego origin.
    if let Some((r, c)) = grid.cell_of(0.0, 0.0, grid.z_centre_m()) {
        let (cx, cy) = (c * scale + scale / 2, (rows - 1 - r) * scale + scale / 2);
        for d in 0..(6 * scale) {
            pic.put(cx + d, cy, [255, 255, 255]);
            pic.put(cx.saturating_sub(d), cy, [255, 255, 255]);
            pic.put(cx, cy + d, [255, 255, 255]);
            pic.put(cx, cy.saturating_sub(d), [255, 255, 255]);
        }
    }
    // Legend.
    let y0 = rows * scale + 4;
    pic.text(4, y0, layers.title, 2, [230, 230, 230]);
    let mut x = 4;
    let mut entries: Vec<(&str, [u8; 3])> =
        MapClass::ALL.iter().map(|c| (c.name(), CLASS_COLOURS[c.mask_index()])).collect();
    if layers.vehicles.is_some() {
        entries.push(("vehicle", VEHICLE_COLOUR));
    }
    entries.push(("lidar", [200, 200, 200]));
    for (name, colour) in entries {
        pic.fill_rect(x, y0 + 22, 14, 14, colour);
        pic.text(x + 18, y0 + 22, name, 2, [230, 230, 230]);
        x += 18 + name.len() * 12 + 16;
    }
    pic
}
