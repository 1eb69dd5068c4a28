//! The BEV grid: ranges, resolution and cell indexing, defined once for training and inference.
//!
//! Frame: the ego frame (x forward, y left, z up), metres. The grid has `rows` cells along y
//! and `cols` cells along x. Row `r` covers `y_min_m + r * resolution_m .. + resolution_m`,
//! column `c` covers `x_min_m + c * resolution_m .. + resolution_m`: row 0 is the
//! **rightmost** strip (smallest y), column 0 the **rearmost** (smallest x). A network output
//! of shape `(B, classes, rows, cols)` uses exactly this layout. The flat cell index is
//! `r * cols + c`.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A BEV grid in the ego frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridSpec {
    /// Lower bound of x (forward), metres, inclusive.
    pub x_min_m: f32,
    /// Upper bound of x, metres, exclusive.
    pub x_max_m: f32,
    /// Lower bound of y (left), metres, inclusive.
    pub y_min_m: f32,
    /// Upper bound of y, metres, exclusive.
    pub y_max_m: f32,
    /// Lower bound of z (up), metres, inclusive.
    pub z_min_m: f32,
    /// Upper bound of z, metres, exclusive (one z bin spans the whole range).
    pub z_max_m: f32,
    /// Cell edge length, metres.
    pub resolution_m: f32,
}

impl GridSpec {
    /// The paper's map setting: x in [-30, 30) m, y in [-15, 15) m, 0.15 m cells (200 x 400).
    pub const MAP_SETTING: GridSpec = GridSpec {
        x_min_m: -30.0,
        x_max_m: 30.0,
        y_min_m: -15.0,
        y_max_m: 15.0,
        z_min_m: -10.0,
        z_max_m: 10.0,
        resolution_m: 0.15,
    };
    /// Vehicle setting 1: 100 m x 50 m at 0.25 m (200 x 400).
    pub const VEHICLE_SETTING_1: GridSpec = GridSpec {
        x_min_m: -50.0,
        x_max_m: 50.0,
        y_min_m: -25.0,
        y_max_m: 25.0,
        z_min_m: -10.0,
        z_max_m: 10.0,
        resolution_m: 0.25,
    };
    /// Vehicle setting 2: 100 m x 100 m at 0.5 m (200 x 200).
    pub const VEHICLE_SETTING_2: GridSpec = GridSpec {
        x_min_m: -50.0,
        x_max_m: 50.0,
        y_min_m: -50.0,
        y_max_m: 50.0,
        z_min_m: -10.0,
        z_max_m: 10.0,
        resolution_m: 0.5,
    };

    /// Checks that the ranges are finite and non-empty and the resolution divides them.
    pub fn validate(&self) -> Result<()> {
        let vals = [
            self.x_min_m,
            self.x_max_m,
            self.y_min_m,
            self.y_max_m,
            self.z_min_m,
            self.z_max_m,
            self.resolution_m,
        ];
        if vals.iter().any(|v| !v.is_finite()) {
            return Err(Error::InvalidArgument(format!("grid has a non-finite value: {self:?}")));
        }
        if self.resolution_m <= 0.0 {
            return Err(Error::InvalidArgument(format!(
                "grid resolution_m must be > 0, found {}",
                self.resolution_m
            )));
        }
        if self.x_max_m <= self.x_min_m || self.y_max_m <= self.y_min_m || self.z_max_m <= self.z_min_m {
            return Err(Error::InvalidArgument(format!("grid has an empty range: {self:?}")));
        }
        for (name, span) in [("x", self.x_max_m - self.x_min_m), ("y", self.y_max_m - self.y_min_m)] {
            let cells = span / self.resolution_m;
            if (cells - cells.round()).abs() > 1e-3 || cells.round() < 1.0 {
                return Err(Error::InvalidArgument(format!(
                    "grid {name} span {span} m is not a whole number of {} m cells",
                    self.resolution_m
                )));
            }
        }
        Ok(())
    }

    /// Number of cells along x (columns).
    pub fn cols(&self) -> usize {
        ((self.x_max_m - self.x_min_m) / self.resolution_m).round() as usize
    }

    /// Number of cells along y (rows).
    pub fn rows(&self) -> usize {
        ((self.y_max_m - self.y_min_m) / self.resolution_m).round() as usize
    }

    /// Number of cells.
    pub fn cells(&self) -> usize {
        self.rows() * self.cols()
    }

    /// The (row, col) of the cell holding the ego-frame point, or `None` outside the grid
    /// (x/y outside the ranges, z outside [z_min, z_max), or not finite).
    #[inline]
    pub fn cell_of(&self, x_in_ego_m: f32, y_in_ego_m: f32, z_in_ego_m: f32) -> Option<(usize, usize)> {
        // The explicit upper bounds matter: in f32, (30 - -30) / 0.15 = 399.99997, so the
        // division alone would put x = x_max_m into the last column.
        if !(z_in_ego_m >= self.z_min_m
            && z_in_ego_m < self.z_max_m
            && x_in_ego_m < self.x_max_m
            && y_in_ego_m < self.y_max_m)
        {
            return None;
        }
        // The binning is `floor((v - min) / resolution)` with an IEEE division: the one
        // definition that the pillarization reproduces bit for bit.
        let c = ((x_in_ego_m - self.x_min_m) / self.resolution_m).floor();
        let r = ((y_in_ego_m - self.y_min_m) / self.resolution_m).floor();
        // NaN fails both comparisons.
        if !(c >= 0.0 && r >= 0.0) {
            return None;
        }
        let (r, c) = (r as usize, c as usize);
        if r < self.rows() && c < self.cols() {
            Some((r, c))
        } else {
            None
        }
    }

    /// The ego-frame (x, y) of the centre of cell (row, col), metres.
    #[inline]
    pub fn cell_centre_m(&self, row: usize, col: usize) -> (f32, f32) {
        (
            self.x_min_m + (col as f32 + 0.5) * self.resolution_m,
            self.y_min_m + (row as f32 + 0.5) * self.resolution_m,
        )
    }

    /// The centre of the single z bin, metres.
    pub fn z_centre_m(&self) -> f32 {
        0.5 * (self.z_min_m + self.z_max_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_setting_is_200_by_400() {
        let g = GridSpec::MAP_SETTING;
        g.validate().unwrap();
        assert_eq!((g.rows(), g.cols()), (200, 400));
        assert_eq!(g.cell_of(-30.0, -15.0, 0.0), Some((0, 0)));
        assert_eq!(g.cell_of(29.99, 14.99, 0.0), Some((199, 399)));
        assert_eq!(g.cell_of(30.0, 0.0, 0.0), None);
        assert_eq!(g.cell_of(0.0, 15.001, 0.0), None);
        assert_eq!(g.cell_of(f32::NAN, 0.0, 0.0), None);
        assert_eq!(g.cell_of(0.0, 0.0, 10.0), None);
        let (x, y) = g.cell_centre_m(0, 0);
        assert!((x + 29.925).abs() < 1e-5 && (y + 14.925).abs() < 1e-5);
    }

    #[test]
    fn vehicle_settings_validate() {
        GridSpec::VEHICLE_SETTING_1.validate().unwrap();
        GridSpec::VEHICLE_SETTING_2.validate().unwrap();
        assert_eq!(GridSpec::VEHICLE_SETTING_2.rows(), 200);
        let bad = GridSpec { resolution_m: 0.7, ..GridSpec::MAP_SETTING };
        assert!(bad.validate().is_err());
    }
}
