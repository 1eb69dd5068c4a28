//! The basic nuScenes map raster (`maps/<token>.png`, the `map` table's `semantic_prior`): an
//! 8-bit grey image at 0.1 m per pixel, 255 on drivable surface and sidewalks, 0 elsewhere,
//! row 0 at the canvas's top edge (largest y) as the devkit's `MapMask` reads it.

use std::path::Path;

use super::geom2::V2;
use super::layout::Layout;
use lidar2map::{Error, Result};

/// Resolution of the raster, metres per pixel (the devkit's default).
pub const MAP_RESOLUTION_M: f64 = 0.1;

/// A grey raster with the scanline polygon fill it needs.
#[derive(Clone, Debug)]
pub struct GreyRaster {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Pixels, row-major, top row first.
    pub pixels: Vec<u8>,
    res_m: f64,
}

impl GreyRaster {
    /// A black raster covering `canvas_m` at `res_m`.
    pub fn new(canvas_m: (f64, f64), res_m: f64) -> Self {
        let (width, height) = ((canvas_m.0 / res_m).ceil() as usize, (canvas_m.1 / res_m).ceil() as usize);
        GreyRaster { width, height, pixels: vec![0; width * height], res_m }
    }

    /// Fills a closed ring (even-odd) with `value`, sampling pixel centres.
    pub fn fill(&mut self, ring: &[V2], value: u8) {
        if ring.len() < 3 {
            return;
        }
        let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in ring {
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
        }
        // Row r covers y in [(H - r - 1) res, (H - r) res).
        let h = self.height as f64;
        let r_top = ((h - y1 / self.res_m).floor().max(0.0)) as usize;
        let r_bot = ((h - y0 / self.res_m).ceil().min(h)) as usize;
        let mut xs: Vec<f64> = Vec::new();
        for r in r_top..r_bot {
            let y = (h - r as f64 - 0.5) * self.res_m;
            xs.clear();
            for i in 0..ring.len() {
                let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
                if (a.y > y) != (b.y > y) {
                    xs.push(a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks(2) {
                let [xa, xb] = pair else { continue };
                let c0 = ((xa / self.res_m - 0.5).ceil().max(0.0)) as usize;
                // Half-open [xa, xb): polygons sharing an edge tile without gaps or overlaps.
                let c1 = ((xb / self.res_m - 0.5).ceil() - 1.0).min(self.width as f64 - 1.0);
                if c1 < 0.0 {
                    continue;
                }
                for c in c0..=(c1 as usize) {
                    self.pixels[r * self.width + c] = value;
                }
            }
        }
    }

    /// Writes an 8-bit greyscale PNG.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        write_png(path, self.width as u32, self.height as u32, png::ColorType::Grayscale, &self.pixels)
    }
}

/// Writes an 8-bit PNG of the given colour type.
pub fn write_png(path: &Path, width: u32, height: u32, colour: png::ColorType, data: &[u8]) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    enc.set_color(colour);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(|e| Error::format(path, format!("PNG header: {e}")))?;
    w.write_image_data(data).map_err(|e| Error::format(path, format!("PNG data: {e}")))?;
    w.finish().map_err(|e| Error::format(path, format!("PNG end: {e}")))
}

/// Rasterises the drivable surface and sidewalks of `layout`.
pub fn semantic_prior(layout: &Layout, canvas_m: (f64, f64)) -> GreyRaster {
    let mut r = GreyRaster::new(canvas_m, MAP_RESOLUTION_M);
    for e in 0..layout.roads.len() {
        r.fill(&layout.road_ring(e), 255);
    }
    for ring in &layout.intersection_rings {
        r.fill(ring, 255);
    }
    for s in &layout.sidewalks {
        r.fill(&Layout::sidewalk_ring(s), 255);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_covers_the_square_with_row_zero_at_the_top() {
        let mut r = GreyRaster::new((10.0, 10.0), 1.0);
        r.fill(&[V2::new(1.0, 7.0), V2::new(3.0, 7.0), V2::new(3.0, 9.0), V2::new(1.0, 9.0)], 255);
        let set: Vec<(usize, usize)> = (0..10)
            .flat_map(|row| (0..10).map(move |c| (row, c)))
            .filter(|&(row, c)| r.pixels[row * 10 + c] == 255)
            .collect();
        // y in [7, 9) -> rows 1 and 2 (row 0 covers y in [9, 10)); x in [1, 3) -> columns 1 and 2.
        assert_eq!(set, vec![(1, 1), (1, 2), (2, 1), (2, 2)]);
    }
}
