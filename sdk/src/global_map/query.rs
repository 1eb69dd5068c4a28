//! Reading a global map: one world point, a world rectangle as a raster, or the map cropped
//! back into an ego-frame grid.
//!
//! Probabilities are the per-class posteriors `sigmoid(l)` of the independent binary filters
//! (they need not sum to 1); the label of an observed cell is the class of largest log-odds.

use super::fusion::sigmoid;
use super::GlobalMap;
use crate::error::{Error, Result};
use crate::grid::GridSpec;
use crate::pose::Pose;

/// The label of a cell no local map has covered.
pub const UNOBSERVED_LABEL: u8 = 255;

/// Largest raster [`GlobalMap::rasterize`] builds, cells.
pub const MAX_RASTER_CELLS: usize = 1 << 26;

/// An axis-aligned rectangle in the world frame, metres (`min` inclusive, `max` exclusive).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldRect {
    /// Smallest x, metres.
    pub x_min_m: f64,
    /// Smallest y, metres.
    pub y_min_m: f64,
    /// Largest x, metres.
    pub x_max_m: f64,
    /// Largest y, metres.
    pub y_max_m: f64,
}

/// The state of one world cell.
#[derive(Clone, Debug, PartialEq)]
pub struct CellEstimate {
    /// Log-odds per class.
    pub log_odds: Vec<f32>,
    /// Posterior probability per class, `sigmoid(log_odds)`.
    pub probabilities: Vec<f32>,
    /// Number of local maps that covered the cell (saturating at 65535).
    pub observations: u16,
}

impl CellEstimate {
    /// The class of largest log-odds, or `None` for an unobserved cell.
    pub fn label(&self) -> Option<u8> {
        if self.observations == 0 {
            return None;
        }
        argmax(&self.log_odds)
    }
}

fn argmax(values: &[f32]) -> Option<u8> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &v) in values.iter().enumerate() {
        if best.is_none_or(|(_, b)| v > b) {
            best = Some((i, v));
        }
    }
    best.map(|(i, _)| i as u8)
}

/// A world rectangle of the map, cell-aligned.
///
/// Cell `(row, col)` covers `x in x_min_m + [col, col + 1) * resolution_m`,
/// `y in y_min_m + [row, row + 1) * resolution_m`: row 0 is the southern edge (smallest y).
///
/// # Shapes
/// `probabilities`: `[classes, rows, cols]`; `labels`, `observations`: `[rows, cols]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Raster {
    /// x of the western edge, metres.
    pub x_min_m: f64,
    /// y of the southern edge, metres.
    pub y_min_m: f64,
    /// Cell edge, metres.
    pub resolution_m: f64,
    /// Cells along y.
    pub rows: usize,
    /// Cells along x.
    pub cols: usize,
    /// Number of classes.
    pub classes: usize,
    /// Posterior per class and cell.
    pub probabilities: Vec<f32>,
    /// Class of largest log-odds, [`UNOBSERVED_LABEL`] where unobserved.
    pub labels: Vec<u8>,
    /// Observations per cell.
    pub observations: Vec<u16>,
}

impl GlobalMap {
    /// The state of the cell holding a world point; an unobserved cell reports exactly the prior.
    /// A tile not in memory is read from disk.
    pub fn cell_at(&self, x_in_world_m: f64, y_in_world_m: f64) -> Result<CellEstimate> {
        let (gx, gy) = self.cell_index(x_in_world_m, y_in_world_m)?;
        let (key, cell) = self.tile_and_cell(gx, gy);
        let classes = self.config.classes();
        let (log_odds, observations) = match self.read_tile(key)? {
            Some(tile) => match tile.counts.get(cell).copied().unwrap_or(0) {
                // Exactly the prior, also where storage rounds it.
                0 => (self.update.prior_log_odds.clone(), 0),
                count => {
                    let mut log_odds = vec![f32::NAN; classes];
                    tile.cell_log_odds(cell, &mut log_odds);
                    (log_odds, count)
                }
            },
            None => (self.update.prior_log_odds.clone(), 0),
        };
        let probabilities = match observations {
            0 => self.config.prior_probabilities.clone(),
            _ => log_odds.iter().map(|&l| sigmoid(l)).collect(),
        };
        Ok(CellEstimate { log_odds, probabilities, observations })
    }

    /// The label at a world point, `None` where unobserved.
    pub fn label_at(&self, x_in_world_m: f64, y_in_world_m: f64) -> Result<Option<u8>> {
        Ok(self.cell_at(x_in_world_m, y_in_world_m)?.label())
    }

    /// The world rectangle covered by the map's tiles, `None` for an empty map.
    pub fn bounds(&self) -> Option<WorldRect> {
        let keys = self.tiles.entries.keys();
        let (mut x0, mut x1, mut y0, mut y1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        for k in keys {
            x0 = x0.min(k.tx);
            x1 = x1.max(k.tx);
            y0 = y0.min(k.ty);
            y1 = y1.max(k.ty);
        }
        if x0 > x1 {
            return None;
        }
        let s = self.config.tile_size_m();
        Some(WorldRect {
            x_min_m: x0 as f64 * s,
            y_min_m: y0 as f64 * s,
            x_max_m: (x1 as f64 + 1.0) * s,
            y_max_m: (y1 as f64 + 1.0) * s,
        })
    }

    /// The cells overlapping `rect` (snapped outwards to the cell grid), at most
    /// [`MAX_RASTER_CELLS`]. Tiles not in memory are read from disk.
    pub fn rasterize(&self, rect: &WorldRect) -> Result<Raster> {
        let res = self.config.resolution_m;
        let (gx0, gy0) = self.cell_index(rect.x_min_m, rect.y_min_m)?;
        let (gx_last, gy_last) = self.cell_index(rect.x_max_m, rect.y_max_m)?;
        // `max` is exclusive: a max on a cell edge does not take the next cell.
        let gx1 = if (gx_last as f64) * res == rect.x_max_m { gx_last } else { gx_last + 1 };
        let gy1 = if (gy_last as f64) * res == rect.y_max_m { gy_last } else { gy_last + 1 };
        if gx1 <= gx0 || gy1 <= gy0 {
            return Err(Error::InvalidArgument(format!("rasterize: rect is empty: {rect:?}")));
        }
        let (cols, rows) = ((gx1 - gx0) as usize, (gy1 - gy0) as usize);
        let classes = self.config.classes();
        if cols.saturating_mul(rows) > MAX_RASTER_CELLS {
            return Err(Error::TooLarge {
                path: Default::default(),
                what: format!("rasterize: {rows} x {cols} cells, at most {MAX_RASTER_CELLS}"),
            });
        }
        let cells = rows * cols;
        let mut probabilities = Vec::with_capacity(classes * cells);
        for &p in &self.config.prior_probabilities {
            probabilities.extend(std::iter::repeat_n(p, cells));
        }
        let mut labels = vec![UNOBSERVED_LABEL; cells];
        let mut observations = vec![0u16; cells];

        let n = self.config.tile_cells as i64;
        let mut buf = vec![0.0f32; n as usize * classes];
        for ty in gy0.div_euclid(n)..=(gy1 - 1).div_euclid(n) {
            for tx in gx0.div_euclid(n)..=(gx1 - 1).div_euclid(n) {
                let key = super::TileKey { tx: tx as i32, ty: ty as i32 };
                let Some(tile) = self.read_tile(key)? else { continue };
                let (cx0, cx1) = (gx0.max(tx * n), gx1.min((tx + 1) * n));
                let len = (cx1 - cx0) as usize;
                for gy in gy0.max(ty * n)..gy1.min((ty + 1) * n) {
                    let tile_cell = ((gy - ty * n) * n + (cx0 - tx * n)) as usize;
                    let out_cell = (gy - gy0) as usize * cols + (cx0 - gx0) as usize;
                    let span = &mut buf[..len * classes];
                    if !tile.span_log_odds(tile_cell, classes, span) {
                        continue;
                    }
                    let counts = tile.counts.get(tile_cell..tile_cell + len).unwrap_or(&[]);
                    for (k, (cell_l, &count)) in span.chunks_exact(classes).zip(counts).enumerate() {
                        // Unobserved cells keep the prior filled in above.
                        if count == 0 {
                            continue;
                        }
                        for (class, &l) in cell_l.iter().enumerate() {
                            probabilities[class * cells + out_cell + k] = sigmoid(l);
                        }
                        observations[out_cell + k] = count;
                        labels[out_cell + k] = argmax(cell_l).unwrap_or(UNOBSERVED_LABEL);
                    }
                }
            }
        }
        Ok(Raster {
            x_min_m: gx0 as f64 * res,
            y_min_m: gy0 as f64 * res,
            resolution_m: res,
            rows,
            cols,
            classes,
            probabilities,
            labels,
            observations,
        })
    }

    /// The map seen from an ego pose: posteriors sampled bilinearly at the centres of `grid`'s
    /// cells mapped into the world with `world_from_ego` (the inverse of
    /// [`GlobalMap::integrate`]'s warp).
    ///
    /// # Shapes
    /// Returns `[classes, grid.rows(), grid.cols()]`.
    pub fn crop_to_ego(&self, grid: &GridSpec, world_from_ego: &Pose) -> Result<Vec<f32>> {
        grid.validate()?;
        let bev = world_from_ego.to_bev();
        let res = self.config.resolution_m;
        let corners = [
            (grid.x_min_m, grid.y_min_m),
            (grid.x_max_m, grid.y_min_m),
            (grid.x_min_m, grid.y_max_m),
            (grid.x_max_m, grid.y_max_m),
        ]
        .map(|(x, y)| bev.ego_to_world(x as f64, y as f64));
        let rect = WorldRect {
            x_min_m: corners.iter().map(|c| c.0).fold(f64::MAX, f64::min) - res,
            y_min_m: corners.iter().map(|c| c.1).fold(f64::MAX, f64::min) - res,
            x_max_m: corners.iter().map(|c| c.0).fold(f64::MIN, f64::max) + res,
            y_max_m: corners.iter().map(|c| c.1).fold(f64::MIN, f64::max) + res,
        };
        let raster = self.rasterize(&rect)?;
        let (rows, cols, classes) = (grid.rows(), grid.cols(), raster.classes);
        let cells = rows * cols;
        let mut out = vec![0.0f32; classes * cells];
        let (x_last, y_last) = ((raster.cols - 1) as f64, (raster.rows - 1) as f64);
        let plane = raster.rows * raster.cols;
        for r in 0..rows {
            for c in 0..cols {
                let (x, y) = grid.cell_centre_m(r, c);
                let (wx, wy) = bev.ego_to_world(x as f64, y as f64);
                let fx = ((wx - raster.x_min_m) / res - 0.5).clamp(0.0, x_last);
                let fy = ((wy - raster.y_min_m) / res - 0.5).clamp(0.0, y_last);
                let x0 = (fx as usize).min(raster.cols.saturating_sub(2));
                let y0 = (fy as usize).min(raster.rows.saturating_sub(2));
                let (ax, ay) = ((fx - x0 as f64) as f32, (fy - y0 as f64) as f32);
                let x1 = (x0 + 1).min(raster.cols - 1);
                let y1 = (y0 + 1).min(raster.rows - 1);
                for class in 0..classes {
                    let p = &raster.probabilities[class * plane..(class + 1) * plane];
                    let at = |yy: usize, xx: usize| p[yy * raster.cols + xx];
                    let top = at(y0, x0) + ax * (at(y0, x1) - at(y0, x0));
                    let bottom = at(y1, x0) + ax * (at(y1, x1) - at(y1, x0));
                    out[class * cells + r * cols + c] = top + ay * (bottom - top);
                }
            }
        }
        Ok(out)
    }
}
