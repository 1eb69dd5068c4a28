//! The settings of a global map: classes, world resolution, tile size, priors, clamping bounds
//! and the storage type. They are saved in the map's manifest.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// How a map stores its per-cell, per-class log-odds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Storage {
    /// 4 bytes per value.
    F32,
    /// 2 bytes per value (IEEE binary16, about 3 significant digits: 0.002 steps near 3.5).
    F16,
}

impl Storage {
    /// Bytes per stored log-odds value.
    pub fn bytes_per_value(self) -> usize {
        match self {
            Storage::F32 => 4,
            Storage::F16 => 2,
        }
    }
}

/// The settings of a [`super::GlobalMap`].
///
/// Frame: the world frame (the log's global / city frame), metres. The world plane is cut into
/// cells of `resolution_m`; cell `(gx, gy)` covers `x in [gx, gx + 1) * resolution_m` and
/// `y in [gy, gy + 1) * resolution_m`. Tiles are squares of `tile_cells x tile_cells` cells;
/// tile `(tx, ty)` holds the cells `gx in tx * tile_cells ..`, `gy in ty * tile_cells ..`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GlobalMapConfig {
    /// Class names, in the order of the local maps' class axis (index 0 is the background).
    pub class_names: Vec<String>,
    /// Cell edge length in the world frame, metres.
    pub resolution_m: f64,
    /// Tile edge length, cells.
    pub tile_cells: usize,
    /// Prior probability of each class; an unobserved cell has exactly these.
    /// An observation equal to the prior carries no information.
    pub prior_probabilities: Vec<f32>,
    /// Lower clamp of the log-odds (OctoMap's default: -2).
    pub log_odds_min: f32,
    /// Upper clamp of the log-odds (OctoMap's default: +3.5).
    pub log_odds_max: f32,
    /// Storage type of the log-odds.
    pub storage: Storage,
    /// Only local-map cells whose centres lie within this distance of the ego origin are
    /// integrated (`None`: the whole local map). LiDAR returns thin out with range, so a
    /// student's far cells are its least reliable; cells beyond the range are left unobserved
    /// by that local map rather than filled with weak evidence.
    #[serde(default)]
    pub max_range_m: Option<f64>,
}

/// Largest tile edge accepted, cells (a tile's cell index must fit a `u32`; 4096 x 4096 x classes
/// values is already 64 MiB per class in f32).
pub const MAX_TILE_CELLS: usize = 4096;

impl GlobalMapConfig {
    /// A map for these classes at `resolution_m`, with 256 x 256-cell tiles, a uniform prior
    /// `1 / classes`, OctoMap's clamping bounds (-2, +3.5) and f16 storage.
    pub fn new(class_names: Vec<String>, resolution_m: f64) -> Self {
        let n = class_names.len().max(1);
        GlobalMapConfig {
            prior_probabilities: vec![1.0 / n as f32; class_names.len()],
            class_names,
            resolution_m,
            tile_cells: 256,
            log_odds_min: -2.0,
            log_odds_max: 3.5,
            storage: Storage::F16,
            max_range_m: None,
        }
    }

    /// The paper's map classes (background, divider, ped_crossing, boundary) at 0.15 m.
    pub fn map_setting() -> Self {
        Self::new(
            ["background", "divider", "ped_crossing", "boundary"].iter().map(|s| s.to_string()).collect(),
            0.15,
        )
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.class_names.len()
    }

    /// Tile edge length, metres.
    pub fn tile_size_m(&self) -> f64 {
        self.tile_cells as f64 * self.resolution_m
    }

    /// The prior log-odds `logit(prior)` of each class.
    pub fn prior_log_odds(&self) -> Vec<f32> {
        self.prior_probabilities.iter().map(|&p| (p / (1.0 - p)).ln()).collect()
    }

    /// Checks the settings; every problem is an [`Error::InvalidArgument`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, expected: &str, found: String| {
            Err(Error::InvalidArgument(format!(
                "global map config: {field}: expected {expected}, found {found}"
            )))
        };
        if self.class_names.is_empty() || self.class_names.len() > 254 {
            return bad("class_names", "1 to 254 classes", self.class_names.len().to_string());
        }
        if !(self.resolution_m.is_finite() && self.resolution_m > 0.0) {
            return bad("resolution_m", "a finite value > 0", self.resolution_m.to_string());
        }
        if !(2..=MAX_TILE_CELLS).contains(&self.tile_cells) {
            return bad("tile_cells", &format!("2 to {MAX_TILE_CELLS}"), self.tile_cells.to_string());
        }
        if self.prior_probabilities.len() != self.class_names.len() {
            return bad(
                "prior_probabilities",
                &format!("{} values (one per class)", self.class_names.len()),
                self.prior_probabilities.len().to_string(),
            );
        }
        if !(self.log_odds_min.is_finite()
            && self.log_odds_max.is_finite()
            && self.log_odds_min < self.log_odds_max)
        {
            return bad(
                "log_odds_min / log_odds_max",
                "finite values with min < max",
                format!("{} / {}", self.log_odds_min, self.log_odds_max),
            );
        }
        if let Some(r) = self.max_range_m {
            if !(r.is_finite() && r > 0.0) {
                return bad("max_range_m", "a finite range > 0 m (or none)", r.to_string());
            }
        }
        for (i, (&p, l)) in self.prior_probabilities.iter().zip(self.prior_log_odds()).enumerate() {
            if !(p > 0.0 && p < 1.0 && (self.log_odds_min..=self.log_odds_max).contains(&l)) {
                return bad(
                    &format!("prior_probabilities[{i}]"),
                    &format!(
                        "a probability in (0, 1) whose log-odds lie in [{}, {}]",
                        self.log_odds_min, self.log_odds_max
                    ),
                    p.to_string(),
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_fields_are_named() {
        let c = GlobalMapConfig::map_setting();
        c.validate().unwrap();
        assert_eq!((c.classes(), c.tile_cells, c.storage), (4, 256, Storage::F16));
        assert!((c.prior_log_odds()[0] - (1.0f32 / 3.0).ln()).abs() < 1e-6);
        let e = GlobalMapConfig { log_odds_min: 4.0, ..c.clone() }.validate().unwrap_err();
        assert!(e.to_string().contains("log_odds_min"), "{e}");
        let e = GlobalMapConfig { prior_probabilities: vec![0.5; 3], ..c.clone() }.validate().unwrap_err();
        assert!(e.to_string().contains("prior_probabilities"), "{e}");
        let e = GlobalMapConfig { prior_probabilities: vec![0.01; 4], ..c.clone() }.validate().unwrap_err();
        assert!(e.to_string().contains("prior_probabilities[0]"), "{e}");
        let e = GlobalMapConfig { resolution_m: 0.0, ..c }.validate().unwrap_err();
        assert!(e.to_string().contains("resolution_m"), "{e}");
    }
}
