//! Side-by-side pictures against the ground truth: one frame (the LiDAR points from above, the
//! predicted labels and the ground-truth labels on the same grid) and a fused global map next
//! to the ground truth of the same world rectangle, each with a legend and a caption.

use super::canvas::Canvas;
use super::legend::{legend, legend_size};
use super::palette::{self, class_colour};
use crate::error::{Error, Result};
use crate::global_map::{Raster, UNOBSERVED_LABEL};
use crate::grid::GridSpec;
use crate::local_map::LocalMap;
use crate::points::Point;

/// Target length in pixels of each panel's longer side.
const PANEL_PIXELS: usize = 600;
/// Margin between panels, pixels.
const MARGIN: usize = 12;
/// Height of the panel titles, pixels.
const TITLE: usize = 24;

/// Paints `labels` (`[rows, cols]`, row-major on `grid`) as a panel of `s`-pixel squares with
/// its top-left corner at (x, y), in the orientation of [`super::render_local_map`]: forward
/// (+x) up, left (+y) left. Background cells stay dark.
fn paint_labels(canvas: &mut Canvas, labels: &[u8], rows: usize, cols: usize, s: usize, x: i64, y: i64) {
    for (cell, &label) in labels.iter().enumerate() {
        if label == 0 {
            continue;
        }
        let (r, c) = (cell / cols, cell % cols);
        let px = x + ((rows - 1 - r) * s) as i64;
        let py = y + ((cols - 1 - c) * s) as i64;
        canvas.fill_rect(px, py, s, s, class_colour(label as usize));
    }
}

fn paint_points(canvas: &mut Canvas, grid: &GridSpec, points_in_ego: &[Point], s: usize, x: i64, y: i64) {
    let mut order: Vec<&Point> = points_in_ego
        .iter()
        .filter(|p| {
            p.x_m >= grid.x_min_m && p.x_m < grid.x_max_m && p.y_m >= grid.y_min_m && p.y_m < grid.y_max_m
        })
        .collect();
    // Bright returns (markings) drawn last so they stay visible.
    order.sort_by(|a, b| a.intensity.total_cmp(&b.intensity));
    for p in order {
        let px = ((grid.y_max_m - p.y_m) / grid.resolution_m * s as f32).floor() as i64;
        let py = ((grid.x_max_m - p.x_m) / grid.resolution_m * s as f32).floor() as i64;
        canvas.set(x + px, y + py, palette::intensity_colour(p.intensity));
    }
}

/// The layout both pictures share: `titles.len()` panels of `panel_w x panel_h` pixels in a
/// row under their titles, the legend to their right and `caption` below. Draws the titles,
/// the panels' borders, the legend and the caption; returns the canvas and each panel's
/// top-left corner for the caller to paint into.
fn titled_panels(
    titles: &[&str],
    panel_w: usize,
    panel_h: usize,
    entries: &[(&str, [u8; 3])],
    caption: &str,
) -> (Canvas, Vec<(i64, i64)>) {
    let (legend_w, legend_h) = legend_size(entries);
    let caption_h = super::font::text_height(caption, 2);
    let n = titles.len();
    let width = MARGIN + n * (panel_w + MARGIN) + legend_w + MARGIN;
    let height = MARGIN + TITLE + panel_h.max(legend_h) + MARGIN + caption_h + MARGIN;
    let mut canvas = Canvas::new(width, height, palette::BACKGROUND);
    let top = (MARGIN + TITLE) as i64;
    let corners: Vec<(i64, i64)> = (0..n).map(|k| ((MARGIN + k * (panel_w + MARGIN)) as i64, top)).collect();
    for (title, &(x, y)) in titles.iter().zip(&corners) {
        canvas.draw_text(x, MARGIN as i64, title, palette::FOREGROUND, 2);
        canvas.stroke_rect(x - 1, y - 1, panel_w + 2, panel_h + 2, palette::PANEL_BORDER);
    }
    legend(&mut canvas, entries, (MARGIN + n * (panel_w + MARGIN)) as i64, top);
    let caption_y = top + (panel_h.max(legend_h) + MARGIN) as i64;
    canvas.draw_text(MARGIN as i64, caption_y, caption, palette::FOREGROUND, 2);
    (canvas, corners)
}

/// Draws three panels of one frame on `prediction`'s grid: the LiDAR points seen from above
/// (coloured by intensity), the predicted labels and the ground-truth `truth_labels`
/// (`[rows, cols]`, row-major, the layout of [`LocalMap::labels`]), then a legend and
/// `caption` (e.g. the frame's name and IoU) below.
///
/// # Errors
/// [`Error::InvalidArgument`] when `truth_labels` does not have one label per grid cell.
pub fn render_comparison(
    prediction: &LocalMap,
    truth_labels: &[u8],
    points_in_ego: &[Point],
    caption: &str,
) -> Result<Canvas> {
    let grid = *prediction.grid();
    let (rows, cols) = (prediction.rows(), prediction.cols());
    if truth_labels.len() != rows * cols {
        return Err(Error::InvalidArgument(format!(
            "comparison picture: ground truth has {} labels, expected {} ({rows} x {cols})",
            truth_labels.len(),
            rows * cols
        )));
    }
    let s = (PANEL_PIXELS / rows.max(cols).max(1)).max(1);
    let (panel_w, panel_h) = (rows * s, cols * s);
    let names = prediction.class_names();
    let entries: Vec<(&str, [u8; 3])> =
        names.iter().enumerate().skip(1).map(|(i, n)| (n.as_str(), class_colour(i))).collect();
    let titles = ["LIDAR FROM ABOVE", "PREDICTION", "GROUND TRUTH"];
    let (mut canvas, corners) = titled_panels(&titles, panel_w, panel_h, &entries, caption);
    for (k, &(x, top)) in corners.iter().enumerate() {
        match k {
            0 => paint_points(&mut canvas, &grid, points_in_ego, s, x, top),
            1 => paint_labels(&mut canvas, prediction.labels(), rows, cols, s, x, top),
            _ => paint_labels(&mut canvas, truth_labels, rows, cols, s, x, top),
        }
        // The ego position: a small cross.
        let ex = x + ((grid.y_max_m / grid.resolution_m) * s as f32) as i64;
        let ey = top + ((grid.x_max_m / grid.resolution_m) * s as f32) as i64;
        canvas.draw_line(ex - 4, ey, ex + 4, ey, palette::FOREGROUND);
        canvas.draw_line(ex, ey - 4, ex, ey + 4, palette::FOREGROUND);
    }
    Ok(canvas)
}

/// Largest side of each panel of [`render_world_comparison`], pixels (bigger rasters are drawn
/// at one pixel per several cells).
const WORLD_PANEL_MAX_PX: usize = 1400;

/// Draws a fused global-map raster next to the ground truth of the same world rectangle, north
/// up (x right, y up), with the ego path in white on both, a legend and `caption`.
///
/// `fused.labels` holds [`crate::global_map::UNOBSERVED_LABEL`] where no local map was seen
/// (drawn in the picture background); observed background cells are drawn in the panel grey.
/// `truth_labels` is `[fused.rows, fused.cols]` on the same cells (row 0 = southern edge).
/// `path_in_world` is the ego trajectory as world (x, y) metres.
///
/// # Errors
/// [`Error::InvalidArgument`] when `truth_labels` does not match the raster.
pub fn render_world_comparison(
    fused: &Raster,
    truth_labels: &[u8],
    class_names: &[String],
    path_in_world: &[(f64, f64)],
    caption: &str,
) -> Result<Canvas> {
    let (rows, cols) = (fused.rows, fused.cols);
    if truth_labels.len() != rows * cols || fused.labels.len() != rows * cols {
        return Err(Error::InvalidArgument(format!(
            "world comparison picture: {} predicted and {} ground-truth labels, expected {} ({rows} x {cols})",
            fused.labels.len(),
            truth_labels.len(),
            rows * cols
        )));
    }
    // Large rasters: one pixel per `stride` cells; small ones: `zoom` pixels per cell.
    let stride = rows.max(cols).div_ceil(WORLD_PANEL_MAX_PX).max(1);
    let zoom = (WORLD_PANEL_MAX_PX / rows.max(cols).max(1)).clamp(1, 4);
    let (panel_w, panel_h) = (cols.div_ceil(stride) * zoom, rows.div_ceil(stride) * zoom);
    let mut entries: Vec<(String, [u8; 3])> =
        class_names
            .iter()
            .enumerate()
            .map(|(i, n)| {
                if i == 0 {
                    (format!("{n} (observed)"), palette::PANEL)
                } else {
                    (n.clone(), class_colour(i))
                }
            })
            .collect();
    entries.push(("unobserved".into(), palette::BACKGROUND));
    entries.push(("ego path".into(), palette::FOREGROUND));
    let entries: Vec<(&str, [u8; 3])> = entries.iter().map(|(n, c)| (n.as_str(), *c)).collect();
    let titles = ["FUSED GLOBAL MAP", "GROUND TRUTH"];
    let (mut canvas, corners) = titled_panels(&titles, panel_w, panel_h, &entries, caption);
    let m_per_px = fused.resolution_m * stride as f64 / zoom as f64;
    for (&(x0, top), labels) in corners.iter().zip([&fused.labels[..], truth_labels]) {
        for row in (0..rows).step_by(stride) {
            for col in (0..cols).step_by(stride) {
                let label = labels[row * cols + col];
                // The ground truth is shown where the fused map was observed, so both panels
                // cover the same area.
                if fused.labels[row * cols + col] == UNOBSERVED_LABEL {
                    continue;
                }
                let colour = if label == 0 { palette::PANEL } else { class_colour(label as usize) };
                let (px, py) = ((col / stride * zoom) as i64, (panel_h - (row / stride + 1) * zoom) as i64);
                canvas.fill_rect(x0 + px, top + py, zoom, zoom, colour);
            }
        }
        let to_px = |(x, y): (f64, f64)| {
            (
                x0 + ((x - fused.x_min_m) / m_per_px).floor() as i64,
                top + panel_h as i64 - 1 - ((y - fused.y_min_m) / m_per_px).floor() as i64,
            )
        };
        for pair in path_in_world.windows(2) {
            let ((ax, ay), (bx, by)) = (to_px(pair[0]), to_px(pair[1]));
            canvas.draw_line(ax, ay, bx, by, palette::FOREGROUND);
        }
    }
    Ok(canvas)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_grid() -> GridSpec {
        GridSpec {
            x_min_m: -4.0,
            x_max_m: 4.0,
            y_min_m: -2.0,
            y_max_m: 2.0,
            z_min_m: -5.0,
            z_max_m: 5.0,
            resolution_m: 1.0,
        }
    }

    #[test]
    fn panels_show_prediction_and_truth_where_they_are() {
        let grid = small_grid();
        let (rows, cols) = (grid.rows(), grid.cols());
        let classes = vec!["background".to_string(), "divider".to_string()];
        // Prediction: class 1 only at cell (0, 0) (rear right); truth: class 1 only at the
        // last cell (front left).
        let mut logits = vec![0.0f32; 2 * rows * cols];
        logits[rows * cols] = 5.0;
        let map = LocalMap::from_logits(grid, classes, &logits).unwrap();
        let mut truth = vec![0u8; rows * cols];
        truth[rows * cols - 1] = 1;
        let pic = render_comparison(&map, &truth, &[], "frame 0").unwrap();
        let s = PANEL_PIXELS / rows.max(cols);
        let top = (MARGIN + TITLE) as i64;
        let panel_x = |k: usize| (MARGIN + k * (rows * s + MARGIN)) as i64;
        // Cell (0, 0) is drawn at the panel's bottom-right corner, the last cell at its top-left.
        let bottom_right =
            |k: usize| pic.get(panel_x(k) + (rows * s) as i64 - 2, top + (cols * s) as i64 - 2);
        let top_left = |k: usize| pic.get(panel_x(k) + 1, top + 1);
        assert_eq!(bottom_right(1), Some(class_colour(1)));
        assert_eq!(top_left(1), Some(palette::BACKGROUND));
        assert_eq!(top_left(2), Some(class_colour(1)));
        assert_eq!(bottom_right(2), Some(palette::BACKGROUND));
        assert!(render_comparison(&map, &truth[1..], &[], "").unwrap_err().to_string().contains("expected"));
    }
    #[test]
    fn world_panels_are_north_up_and_hide_unobserved_truth() {
        // 2 rows (y) x 3 cols (x); row 0 is the southern edge.
        let fused = Raster {
            x_min_m: 10.0,
            y_min_m: 20.0,
            resolution_m: 1.0,
            rows: 2,
            cols: 3,
            classes: 2,
            probabilities: vec![0.5; 12],
            labels: vec![1, 0, UNOBSERVED_LABEL, 0, 0, 0],
            observations: vec![1, 1, 0, 1, 1, 1],
        };
        let truth = vec![0, 0, 1, 1, 0, 0];
        let names = vec!["background".to_string(), "divider".to_string()];
        // The path runs north along column 1.
        let pic =
            render_world_comparison(&fused, &truth, &names, &[(11.5, 20.5), (11.5, 21.5)], "x").unwrap();
        let top = (MARGIN + TITLE) as i64;
        // A small raster is zoomed to 4 pixels per cell: panels of 12 x 8 pixels.
        let (left, right) = (MARGIN as i64, (MARGIN + 12 + MARGIN) as i64);
        // Fused panel: the south-west cell is bottom-left; unobserved stays background.
        assert_eq!(pic.get(left + 1, top + 5), Some(class_colour(1)));
        assert_eq!(pic.get(left + 9, top + 5), Some(palette::BACKGROUND));
        assert_eq!(pic.get(left + 1, top + 1), Some(palette::PANEL));
        assert_eq!(pic.get(left + 9, top + 1), Some(palette::PANEL));
        assert_eq!(pic.get(left + 6, top + 3), Some(palette::FOREGROUND));
        // Truth panel: row 1 col 0 is a divider (top-left); the unobserved cell hides its label.
        assert_eq!(pic.get(right + 1, top + 1), Some(class_colour(1)));
        assert_eq!(pic.get(right + 9, top + 5), Some(palette::BACKGROUND));
        assert_eq!(pic.get(right + 9, top + 1), Some(palette::PANEL));
        assert!(render_world_comparison(&fused, &truth[1..], &names, &[], "").is_err());
    }
}
