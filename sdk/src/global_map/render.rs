//! A picture of a whole global map (drawn with the shared [`crate::render`] canvas, palette and
//! legend): north up, each cell coloured by its label (observed background in the panel grey,
//! unobserved cells in the picture background), the ego trajectory in white with the last
//! pose marked, and a panel with the legend and the map's facts.

use std::path::Path;

use super::GlobalMap;
use crate::error::{Error, Result};
use crate::render::palette::{self, class_colour};
use crate::render::{font, legend, legend_size, Canvas};

/// Largest map side in the picture, pixels; larger maps are drawn at one pixel per several cells.
const MAX_SIDE_PX: usize = 4096;
/// Margin around the map and the panel, pixels.
const MARGIN: usize = 12;
/// Colour of observed background cells.
const OBSERVED_BACKGROUND: [u8; 3] = palette::PANEL;

/// What [`GlobalMap::render`] drew.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderInfo {
    /// Picture width, pixels.
    pub width_px: u32,
    /// Picture height, pixels.
    pub height_px: u32,
    /// Map cells per pixel along each axis.
    pub cells_per_px: u32,
    /// World x of the map area's left edge, metres.
    pub x_min_m: f64,
    /// World y of the map area's top edge, metres.
    pub y_max_m: f64,
}

impl RenderInfo {
    /// The picture pixel (x right, y down) of a world point.
    pub fn pixel_of(&self, x_in_world_m: f64, y_in_world_m: f64, resolution_m: f64) -> (i64, i64) {
        let m_per_px = resolution_m * self.cells_per_px as f64;
        (
            MARGIN as i64 + ((x_in_world_m - self.x_min_m) / m_per_px).floor() as i64,
            MARGIN as i64 + ((self.y_max_m - y_in_world_m) / m_per_px).floor() as i64,
        )
    }
}

impl GlobalMap {
    /// Draws the whole map (north up, labels, ego trajectory, legend; see `global_map::render`).
    /// Tiles not in memory are read from disk one at a time.
    pub fn render(&self) -> Result<(Canvas, RenderInfo)> {
        let Some(bounds) = self.bounds() else {
            return Err(Error::InvalidArgument("render: the map has no tiles".into()));
        };
        let (res, n, classes) = (self.config.resolution_m, self.config.tile_cells, self.config.classes());
        let cells_x = ((bounds.x_max_m - bounds.x_min_m) / res).round() as usize;
        let cells_y = ((bounds.y_max_m - bounds.y_min_m) / res).round() as usize;
        let stride = cells_x.max(cells_y).div_ceil(MAX_SIDE_PX).max(1);
        let (map_w, map_h) = (cells_x.div_ceil(stride), cells_y.div_ceil(stride));

        let mut names: Vec<String> = self.config.class_names.clone();
        if let Some(first) = names.first_mut() {
            *first = format!("{first} (observed)");
        }
        let mut entries: Vec<(&str, [u8; 3])> = names
            .iter()
            .enumerate()
            .map(|(i, name)| (name.as_str(), if i == 0 { OBSERVED_BACKGROUND } else { class_colour(i) }))
            .collect();
        entries.extend([("unobserved", palette::BACKGROUND), ("ego trajectory", palette::FOREGROUND)]);
        let info = format!(
            "global map, world frame\nnorth up\ncell {res} m, {} m per px\n{} tiles of {} m\n{} poses\nx {:.1} .. {:.1} m\ny {:.1} .. {:.1} m",
            res * stride as f64,
            self.tile_count(),
            self.config.tile_size_m(),
            self.trajectory.len(),
            bounds.x_min_m,
            bounds.x_max_m,
            bounds.y_min_m,
            bounds.y_max_m
        );
        let (legend_w, legend_h) = legend_size(&entries);
        let panel_w = legend_w.max(font::text_width(&info, 1));
        let panel_h = legend_h + MARGIN + font::text_height(&info, 1);
        let width = MARGIN + map_w + MARGIN + panel_w + MARGIN;
        let height = MARGIN + map_h.max(panel_h) + MARGIN;
        let mut canvas = Canvas::new(width, height, palette::BACKGROUND);
        let render_info = RenderInfo {
            width_px: width as u32,
            height_px: height as u32,
            cells_per_px: stride as u32,
            x_min_m: bounds.x_min_m,
            y_max_m: bounds.y_max_m,
        };

        // Cells, tile by tile, every `stride`-th cell counted from the top-left corner.
        let (gx0, gy_top) =
            ((bounds.x_min_m / res).round() as i64, (bounds.y_max_m / res).round() as i64 - 1);
        let mut log_odds = vec![0.0f32; classes];
        for key in self.tile_keys() {
            let Some(tile) = self.read_tile(key)? else { continue };
            for row in 0..n {
                let from_top = (gy_top - (key.ty as i64 * n as i64 + row as i64)) as usize;
                if !from_top.is_multiple_of(stride) {
                    continue;
                }
                for col in 0..n {
                    let from_left = (key.tx as i64 * n as i64 + col as i64 - gx0) as usize;
                    let cell = row * n + col;
                    if !from_left.is_multiple_of(stride) || tile.counts.get(cell).is_none_or(|&c| c == 0) {
                        continue;
                    }
                    tile.cell_log_odds(cell, &mut log_odds);
                    let label =
                        (1..classes).fold(0, |best, c| if log_odds[c] > log_odds[best] { c } else { best });
                    let colour = if label == 0 { OBSERVED_BACKGROUND } else { class_colour(label) };
                    let (x, y) = ((MARGIN + from_left / stride) as i64, (MARGIN + from_top / stride) as i64);
                    canvas.set(x, y, colour);
                }
            }
        }
        // The trajectory and the last pose.
        let pixels: Vec<(i64, i64)> = self
            .trajectory
            .iter()
            .map(|p| p.translation_m())
            .map(|t| render_info.pixel_of(t[0], t[1], res))
            .collect();
        for pair in pixels.windows(2) {
            // Two pixels wide, so it shows on large maps.
            for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
                let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
                canvas.draw_line(x0 + dx, y0 + dy, x1 + dx, y1 + dy, palette::FOREGROUND);
            }
        }
        if let Some(&(x, y)) = pixels.last() {
            canvas.fill_rect(x - 2, y - 2, 5, 5, palette::FOREGROUND);
        }
        // The panel.
        let panel_x = (MARGIN + map_w + MARGIN) as i64;
        legend(&mut canvas, &entries, panel_x, MARGIN as i64);
        canvas.draw_text(panel_x, (MARGIN + legend_h + MARGIN) as i64, &info, palette::FOREGROUND, 1);
        Ok((canvas, render_info))
    }

    /// Draws the whole map ([`GlobalMap::render`]) and writes it as a PNG to `path`.
    pub fn render_png(&self, path: &Path) -> Result<RenderInfo> {
        let (canvas, info) = self.render()?;
        canvas.save_png(path)?;
        Ok(info)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::integrate_frames;
    use super::super::{GlobalMap, GlobalMapConfig};
    use super::*;

    #[test]
    fn picture_shows_the_labels_the_trajectory_and_a_legend() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("map.png");
        let mut map = GlobalMap::new(GlobalMapConfig::map_setting()).unwrap();
        integrate_frames(&mut map, 0..6);
        let info = map.render_png(&path).unwrap();
        let canvas = Canvas::load_png(&path).unwrap();
        assert_eq!((canvas.width(), canvas.height()), (info.width_px as usize, info.height_px as usize));
        let res = map.config().resolution_m;

        // The last pose is marked in white.
        let t = map.trajectory().last().unwrap().translation_m();
        let (x, y) = info.pixel_of(t[0], t[1], res);
        assert_eq!(canvas.get(x, y), Some(palette::FOREGROUND));
        // Each cell's pixel has its label's colour; unobserved cells the background.
        let raster = map.rasterize(&map.bounds().unwrap()).unwrap();
        assert_eq!(info.cells_per_px, 1);
        let (mut unobserved, mut observed) = (0, 0);
        for row in (0..raster.rows).step_by(7) {
            for col in (0..raster.cols).step_by(7) {
                let (wx, wy) =
                    (raster.x_min_m + (col as f64 + 0.5) * res, raster.y_min_m + (row as f64 + 0.5) * res);
                let colour = canvas.get(info.pixel_of(wx, wy, res).0, info.pixel_of(wx, wy, res).1).unwrap();
                if colour == palette::FOREGROUND {
                    continue; // under the trajectory
                }
                let expected = match raster.labels[row * raster.cols + col] {
                    super::super::UNOBSERVED_LABEL => {
                        unobserved += 1;
                        palette::BACKGROUND
                    }
                    0 => {
                        observed += 1;
                        OBSERVED_BACKGROUND
                    }
                    l => {
                        observed += 1;
                        class_colour(l as usize)
                    }
                };
                assert_eq!(colour, expected, "world ({wx}, {wy})");
            }
        }
        assert!(unobserved > 100 && observed > 100, "{unobserved} unobserved, {observed} observed");
        // The legend panel right of the map.
        let legend_colours: Vec<[u8; 3]> = (0..canvas.height() as i64)
            .flat_map(|y| (0..canvas.width() as i64).map(move |x| (x, y)))
            .filter_map(|(x, y)| canvas.get(x, y))
            .collect();
        for c in 1..4 {
            assert!(legend_colours.contains(&class_colour(c)));
        }
        assert!(map.render_png(&tmp.path().join("missing/dir/map.png")).is_err());
        assert!(GlobalMap::new(GlobalMapConfig::map_setting()).unwrap().render().is_err());
    }
}
