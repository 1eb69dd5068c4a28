//! Pictures of a [`LocalMap`]: a colour picture for people and a label PNG for programs.

use std::path::Path;

use super::canvas::Canvas;
use super::legend::{legend, legend_size};
use super::palette::{self, class_colour};
use super::png_file;
use crate::error::{Error, Result};
use crate::local_map::LocalMap;
use crate::points::Point;

/// Target length in pixels of the picture's longer map side.
const TARGET_PIXELS: usize = 800;
/// Margin around the map and the panel, pixels.
const MARGIN: usize = 12;

/// Draws `map` seen from above: forward (+x) points up, left (+y) points left, so the ego
/// vehicle drives up the picture. Each cell is a square of pixels coloured by its label,
/// brighter where the label's probability is higher; background cells stay dark. When given,
/// `points_in_ego` are drawn over them in grey (half-blended over class cells, so both show). A white triangle marks the ego
/// origin, a bar in the lower-left corner gives the scale in metres, and a panel on the right
/// holds the legend (class names and colours) and the grid's facts.
pub fn render_local_map(map: &LocalMap, points_in_ego: Option<&[Point]>) -> Canvas {
    let grid = *map.grid();
    let (rows, cols) = (map.rows(), map.cols());
    let s = (TARGET_PIXELS / rows.max(cols).max(1)).max(1);
    // Picture axes: right = -y (rows reversed), down = -x (columns reversed).
    let (map_w, map_h) = (rows * s, cols * s);

    let names: Vec<String> = map.class_names().to_vec();
    let mut entries: Vec<(&str, [u8; 3])> =
        names.iter().enumerate().map(|(i, n)| (n.as_str(), class_colour(i))).collect();
    if points_in_ego.is_some() {
        entries.push(("LiDAR points", palette::POINT_GREY));
    }
    entries.push(("ego vehicle", palette::FOREGROUND));
    let info = format!(
        "local map, ego frame\nup: forward (+x)\nleft: left (+y)\ncells: {} (x) by {} (y)\ncell size {} m\nx {} .. {} m\ny {} .. {} m",
        cols, rows, grid.resolution_m, grid.x_min_m, grid.x_max_m, grid.y_min_m, grid.y_max_m
    );
    let (legend_w, legend_h) = legend_size(&entries);
    let info_w = super::font::text_width(&info, 1);
    let info_h = super::font::text_height(&info, 1);
    let panel_w = legend_w.max(info_w);
    let panel_h = legend_h + MARGIN + info_h;

    let width = MARGIN + map_w + MARGIN + panel_w + MARGIN;
    let height = MARGIN + map_h.max(panel_h) + MARGIN;
    let mut canvas = Canvas::new(width, height, palette::BACKGROUND);
    let (ox, oy) = (MARGIN as i64, MARGIN as i64);

    // Ego (x, y) metres to picture pixels.
    let to_px = |x_m: f32, y_m: f32| -> (i64, i64) {
        let px = ((grid.y_max_m - y_m) / grid.resolution_m * s as f32).floor() as i64;
        let py = ((grid.x_max_m - x_m) / grid.resolution_m * s as f32).floor() as i64;
        (ox + px, oy + py)
    };

    let cells = grid.cells();
    for (cell, &label) in map.labels().iter().enumerate() {
        if label == 0 {
            continue;
        }
        let (r, c) = (cell / cols, cell % cols);
        let p = map.probabilities().get(label as usize * cells + cell).copied().unwrap_or(1.0);
        let colour = palette::mix(palette::BACKGROUND, class_colour(label as usize), 0.4 + 0.6 * p);
        let x = ox + ((rows - 1 - r) * s) as i64;
        let y = oy + ((cols - 1 - c) * s) as i64;
        canvas.fill_rect(x, y, s, s, colour);
    }
    if let Some(points) = points_in_ego {
        for p in points {
            let inside = p.x_m >= grid.x_min_m
                && p.x_m < grid.x_max_m
                && p.y_m >= grid.y_min_m
                && p.y_m < grid.y_max_m;
            if inside {
                let (x, y) = to_px(p.x_m, p.y_m);
                // Over background cells in full grey, over class cells half-blended so both show.
                if canvas.get(x, y) == Some(palette::BACKGROUND) {
                    canvas.set(x, y, palette::POINT_GREY);
                } else {
                    canvas.blend(x, y, palette::POINT_GREY, 0.5);
                }
            }
        }
    }

    canvas.stroke_rect(ox - 1, oy - 1, map_w + 2, map_h + 2, palette::PANEL_BORDER);

    // Ego marker: a triangle pointing forward (up), about 2 m long.
    if grid.cell_of(0.0, 0.0, grid.z_centre_m()).is_some() {
        let (ex, ey) = to_px(0.0, 0.0);
        let half = ((1.0 / grid.resolution_m) * s as f32).round().max(3.0) as i64;
        let (tip, base_l, base_r) =
            ((ex, ey - half), (ex - half / 2 - 1, ey + half), (ex + half / 2 + 1, ey + half));
        canvas.draw_line(tip.0, tip.1, base_l.0, base_l.1, palette::FOREGROUND);
        canvas.draw_line(tip.0, tip.1, base_r.0, base_r.1, palette::FOREGROUND);
        canvas.draw_line(base_l.0, base_l.1, base_r.0, base_r.1, palette::FOREGROUND);
    }

    draw_scale_bar(&mut canvas, &grid, s, ox, oy + map_h as i64);

    let px = ox + (map_w + MARGIN) as i64;
    legend(&mut canvas, &entries, px, oy);
    canvas.draw_text(px, oy + (legend_h + MARGIN) as i64, &info, palette::FOREGROUND, 1);
    canvas
}

/// A bar of a round length (about a third of the map's width) in the lower-left corner whose
/// bottom-left is (x, bottom).
fn draw_scale_bar(canvas: &mut Canvas, grid: &crate::grid::GridSpec, s: usize, x: i64, bottom: i64) {
    let width_m = grid.y_max_m - grid.y_min_m;
    let nice = [0.5f32, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0];
    let length_m = nice.iter().copied().rfind(|&l| l <= width_m / 3.0).unwrap_or(nice[0]);
    let length_px = (length_m / grid.resolution_m * s as f32).round() as i64;
    let (x0, y) = (x + 10, bottom - 12);
    let x1 = x0 + length_px;
    let label = format!("{length_m} m");
    // A dark backing so the bar reads over any class colour.
    let back_w = (length_px.max(super::font::text_width(&label, 2) as i64) + 12) as usize;
    canvas.fill_rect(x0 - 6, y - 25, back_w, 33, palette::BACKGROUND);
    for dy in 0..3 {
        canvas.draw_line(x0, y + dy, x1, y + dy, palette::FOREGROUND);
    }
    canvas.draw_line(x0, y - 5, x0, y + 2, palette::FOREGROUND);
    canvas.draw_line(x1, y - 5, x1, y + 2, palette::FOREGROUND);
    canvas.draw_text(x0, y - 20, &label, palette::FOREGROUND, 2);
}

/// Writes the labels of `map` as an 8-bit greyscale PNG whose pixel values are class indices.
///
/// Layout: the grid's own, not the picture's: width = `cols` (x), height = `rows` (y); pixel
/// (column `c`, row `r`) is grid cell (r, c), so the PNG's top row is grid row 0, the strip at
/// `y_min_m` (the rightmost strip), and its left column is grid column 0 (the rearmost strip,
/// `x_min_m`). Read it back with [`read_labels_png`].
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_labels_png(map: &LocalMap, path: impl AsRef<Path>) -> Result<()> {
    write_label_raster_png(map.labels(), map.rows(), map.cols(), path)
}

/// Writes any label raster (`[rows, cols]` class indices, row-major, e.g. a ground truth on a
/// local map's grid) in the layout of [`write_labels_png`].
///
/// # Errors
/// [`Error::InvalidArgument`] when `labels` is not `rows * cols` long; [`Error::Io`] naming the
/// file.
pub fn write_label_raster_png(labels: &[u8], rows: usize, cols: usize, path: impl AsRef<Path>) -> Result<()> {
    if labels.len() != rows * cols {
        return Err(Error::InvalidArgument(format!(
            "label PNG {}: {} labels, expected {rows} x {cols}",
            path.as_ref().display(),
            labels.len()
        )));
    }
    png_file::write_png(path.as_ref(), cols, rows, png::ColorType::Grayscale, labels)
}

/// Reads a label PNG written by [`write_labels_png`]: `(rows, cols, labels [rows, cols])`.
///
/// # Errors
/// [`Error::Io`], or [`Error::Format`] for a PNG that is not 8-bit greyscale.
pub fn read_labels_png(path: impl AsRef<Path>) -> Result<(usize, usize, Vec<u8>)> {
    let path = path.as_ref();
    let (width, height, colour, pixels) = png_file::read_png(path)?;
    if colour != png::ColorType::Grayscale {
        return Err(Error::format(
            path,
            format!("colour type: expected 8-bit greyscale labels, found {colour:?}"),
        ));
    }
    Ok((height, width, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridSpec;

    /// A 20 m x 10 m grid at 1 m: 10 rows x 20 cols; class 1 in row 0 (rightmost strip),
    /// class 2 in the last column (front strip).
    fn map() -> LocalMap {
        let grid = GridSpec {
            x_min_m: -10.0,
            x_max_m: 10.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            z_min_m: -3.0,
            z_max_m: 3.0,
            resolution_m: 1.0,
        };
        let (rows, cols) = (10, 20);
        let mut logits = vec![0f32; 3 * rows * cols];
        for c in 0..cols {
            logits[rows * cols + c] = 5.0; // class 1, row 0
        }
        for r in 1..rows {
            logits[2 * rows * cols + r * cols + cols - 1] = 5.0; // class 2, last column
        }
        LocalMap::from_logits(grid, vec!["bg".into(), "one".into(), "two".into()], &logits).unwrap()
    }

    #[test]
    fn picture_orientation_forward_up_left_left() {
        let m = map();
        let s = TARGET_PIXELS / 20;
        let points = [Point { x_m: -5.5, y_m: 4.5, z_m: 0.0, intensity: 1.0, time_lag_s: 0.0 }];
        let c = render_local_map(&m, Some(&points));
        let (ox, oy) = (MARGIN as i64, MARGIN as i64);
        let centre = |row: usize, col: usize| {
            (ox + ((10 - 1 - row) * s + s / 2) as i64, oy + ((20 - 1 - col) * s + s / 2) as i64)
        };
        // Row 0 (rightmost, y = -5 m) is the right edge of the map area.
        let (x, y) = centre(0, 5);
        assert_eq!(c.get(x, y).map(|p| p[0] > p[2]), Some(true), "class 1 (amber) on the right");
        // The last column (front) is the top edge.
        let (x, y) = centre(5, 19);
        let px = c.get(x, y).unwrap();
        assert!(px[2] > px[0], "class 2 (blue) at the top, found {px:?}");
        // The rear-left point (x = -5.5, y = 4.5) is on the left edge, in the lower part (above
        // the scale bar's backing in the bottom-left corner), in grey.
        let (x, y) = (ox + s as i64 / 2, oy + (15 * s + s / 2) as i64);
        assert_eq!(c.get(x, y), Some(palette::POINT_GREY));
        assert!(c.width() > 10 * s + 100 && c.height() >= 20 * s);
        // A legend swatch of class 1 and the ego triangle exist.
        let amber = class_colour(1);
        let count = |rgb: [u8; 3]| c.pixels().chunks(3).filter(|p| *p == rgb).count();
        assert!(count(amber) >= 12 * 12, "legend swatch");
        let (ex, ey) = (ox + (5 * s) as i64, oy + (10 * s) as i64);
        assert_eq!(c.get(ex, ey - s as i64), Some(palette::FOREGROUND), "ego marker tip, 1 m ahead");
    }

    #[test]
    fn labels_png_round_trip_keeps_grid_layout() {
        let m = map();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("labels.png");
        write_labels_png(&m, &path).unwrap();
        let (rows, cols, labels) = read_labels_png(&path).unwrap();
        assert_eq!((rows, cols), (10, 20));
        assert_eq!(labels, m.labels());
        assert_eq!(labels[5], 1, "top PNG row = grid row 0 = class 1");
        assert_eq!(labels[3 * 20 + 19], 2);
        // An RGB picture is not a label PNG.
        let rgb = dir.path().join("rgb.png");
        render_local_map(&m, None).save_png(&rgb).unwrap();
        assert_eq!(read_labels_png(&rgb).unwrap_err().code(), crate::ErrorCode::Format);
    }
}
