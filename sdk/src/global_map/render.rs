//! A PNG picture of a whole global map: labels coloured per class (black where unobserved),
//! north up, the ego trajectory in white, a legend strip of class swatches on the left (the
//! class names are in the PNG's `legend` text chunk).

use std::path::Path;

use super::query::UNOBSERVED_LABEL;
use super::GlobalMap;
use crate::error::{Error, Result};

/// Largest picture side, pixels; larger maps are drawn at one pixel per several cells.
const MAX_SIDE_PX: usize = 8192;
const LEGEND_PX: usize = 24;
const SWATCH_PX: usize = 14;

/// What [`GlobalMap::render_png`] drew.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderInfo {
    /// Picture width, pixels (legend strip included).
    pub width_px: u32,
    /// Picture height, pixels.
    pub height_px: u32,
    /// Map cells per pixel along each axis.
    pub cells_per_px: u32,
}

/// The colour of a class (0 = background).
fn class_colour(class: u8) -> [u8; 3] {
    const FIXED: [[u8; 3]; 4] = [[60, 60, 60], [255, 170, 0], [0, 190, 255], [255, 50, 90]];
    match FIXED.get(class as usize) {
        Some(c) => *c,
        None => {
            let h = (class as u32).wrapping_mul(2_654_435_761);
            [(h >> 24) as u8 | 0x40, (h >> 16) as u8 | 0x40, (h >> 8) as u8 | 0x40]
        }
    }
}

impl GlobalMap {
    /// Writes the whole map as a PNG to `path`.
    pub fn render_png(&self, path: &Path) -> Result<RenderInfo> {
        let Some(bounds) = self.bounds() else {
            return Err(Error::InvalidArgument("render: the map has no tiles".into()));
        };
        let res = self.config.resolution_m;
        let n = self.config.tile_cells;
        let (cells_x, cells_y) = (
            ((bounds.x_max_m - bounds.x_min_m) / res).round() as usize,
            ((bounds.y_max_m - bounds.y_min_m) / res).round() as usize,
        );
        let stride = cells_x.max(cells_y).div_ceil(MAX_SIDE_PX).max(1);
        let (map_w, map_h) = (cells_x.div_ceil(stride), cells_y.div_ceil(stride));
        let classes = self.config.classes();
        let width = map_w + LEGEND_PX;
        let height = map_h.max(classes * (SWATCH_PX + 4) + 4);
        let mut rgb = vec![0u8; width * height * 3];
        let mut put = |x: usize, y: usize, c: [u8; 3]| {
            if x < width && y < height {
                let i = (y * width + x) * 3;
                rgb[i..i + 3].copy_from_slice(&c);
            }
        };
        // Map cells, tile by tile (tiles not in memory are read from disk one at a time).
        let (gx0, gy0) = ((bounds.x_min_m / res).round() as i64, (bounds.y_min_m / res).round() as i64);
        let mut log_odds = vec![0.0f32; classes];
        for key in self.tile_keys() {
            let Some(tile) = self.read_tile(key)? else { continue };
            for row in 0..n {
                let gy = key.ty as i64 * n as i64 + row as i64;
                let from_top = (gy0 + cells_y as i64 - 1 - gy) as usize;
                if !from_top.is_multiple_of(stride) {
                    continue;
                }
                for col in 0..n {
                    let from_left = (key.tx as i64 * n as i64 + col as i64 - gx0) as usize;
                    if !from_left.is_multiple_of(stride) {
                        continue;
                    }
                    let cell = row * n + col;
                    let label = if tile.counts.get(cell).copied().unwrap_or(0) == 0 {
                        UNOBSERVED_LABEL
                    } else {
                        tile.cell_log_odds(cell, &mut log_odds);
                        let mut best = 0;
                        for c in 1..classes {
                            if log_odds[c] > log_odds[best] {
                                best = c;
                            }
                        }
                        best as u8
                    };
                    if label != UNOBSERVED_LABEL {
                        put(LEGEND_PX + from_left / stride, from_top / stride, class_colour(label));
                    }
                }
            }
        }
        // The trajectory.
        let to_px = |x: f64, y: f64| {
            (
                LEGEND_PX as f64 + (x - bounds.x_min_m) / (res * stride as f64),
                (bounds.y_max_m - y) / (res * stride as f64),
            )
        };
        let points: Vec<(f64, f64)> =
            self.trajectory.iter().map(|p| p.translation_m()).map(|t| to_px(t[0], t[1])).collect();
        for pair in points.windows(2) {
            let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
            let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
            for s in 0..=steps {
                let t = s as f64 / steps as f64;
                put((x0 + t * (x1 - x0)) as usize, (y0 + t * (y1 - y0)) as usize, [255, 255, 255]);
            }
        }
        if let Some(&(x, y)) = points.last() {
            for dy in 0..5 {
                for dx in 0..5 {
                    put(
                        (x as usize + dx).saturating_sub(2),
                        (y as usize + dy).saturating_sub(2),
                        [255, 255, 255],
                    );
                }
            }
        }
        // The legend strip.
        for class in 0..classes {
            let top = 4 + class * (SWATCH_PX + 4);
            for y in top..top + SWATCH_PX {
                for x in 5..5 + SWATCH_PX {
                    put(x, y, class_colour(class as u8));
                }
            }
        }
        let legend = self
            .config
            .class_names
            .iter()
            .enumerate()
            .map(|(i, name)| {
                let [r, g, b] = class_colour(i as u8);
                format!("{i} {name} #{r:02x}{g:02x}{b:02x}")
            })
            .collect::<Vec<_>>()
            .join("; ");

        let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let png_err = |e: png::EncodingError| Error::format(path, format!("png encoding: {e}"));
        let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.add_text_chunk("legend".into(), format!("{legend}; unobserved #000000")).map_err(png_err)?;
        encoder
            .add_text_chunk("scale".into(), format!("{} m per pixel, north up", res * stride as f64))
            .map_err(png_err)?;
        let mut writer = encoder.write_header().map_err(png_err)?;
        writer.write_image_data(&rgb).map_err(png_err)?;
        writer.finish().map_err(png_err)?;
        Ok(RenderInfo { width_px: width as u32, height_px: height as u32, cells_per_px: stride as u32 })
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::integrate_frames;
    use super::super::{GlobalMap, GlobalMapConfig};
    use super::*;

    #[test]
    fn png_shows_the_classes_the_trajectory_and_a_legend() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("map.png");
        let mut map = GlobalMap::new(GlobalMapConfig::map_setting()).unwrap();
        integrate_frames(&mut map, 0..6);
        let info = map.render_png(&path).unwrap();

        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let legend = reader
            .info()
            .uncompressed_latin1_text
            .iter()
            .find(|t| t.keyword == "legend")
            .map(|t| t.text.clone())
            .unwrap();
        for name in &map.config().class_names {
            assert!(legend.contains(name.as_str()), "{legend}");
        }
        let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
        let frame = reader.next_frame(&mut rgb).unwrap();
        assert_eq!((frame.width, frame.height), (info.width_px, info.height_px));
        let width = frame.width as usize;
        let px = |x: usize, y: usize| -> [u8; 3] {
            let i = (y * width + x) * 3;
            [rgb[i], rgb[i + 1], rgb[i + 2]]
        };
        // The last pose is drawn in white; the legend swatches carry the class colours.
        let bounds = map.bounds().unwrap();
        let t = map.trajectory().last().unwrap().translation_m();
        let res = map.config().resolution_m * info.cells_per_px as f64;
        let (x, y) =
            (LEGEND_PX + ((t[0] - bounds.x_min_m) / res) as usize, ((bounds.y_max_m - t[1]) / res) as usize);
        assert_eq!(px(x, y), [255, 255, 255]);
        for class in 0..4u8 {
            assert_eq!(
                px(5 + SWATCH_PX / 2, 4 + class as usize * (SWATCH_PX + 4) + SWATCH_PX / 2),
                class_colour(class)
            );
        }
        // Observed cells are coloured by their label; the map has both observed and unobserved cells.
        let map_pixels: Vec<[u8; 3]> = (0..frame.height as usize)
            .flat_map(|y| (LEGEND_PX..width).map(move |x| (x, y)))
            .map(|(x, y)| px(x, y))
            .collect();
        let coloured = map_pixels.iter().filter(|p| (0..4).any(|c| **p == class_colour(c))).count();
        let black = map_pixels.iter().filter(|p| **p == [0, 0, 0]).count();
        assert!(coloured > 10_000 && black > 1_000, "{coloured} coloured, {black} black");
        assert!(map.render_png(&tmp.path().join("missing/dir/map.png")).is_err());
    }
}
