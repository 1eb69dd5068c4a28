//! Global maps: local maps warped into the world frame with the ego pose and fused over time
//! by per-cell, per-class Bayesian log-odds filtering, in square tiles.
//!
//! Frames: local maps are in the ego frame ([`GridSpec`](crate::grid::GridSpec) layout); the map is in the world
//! frame (the log's global / city frame), metres, cut into cells of
//! [`GlobalMapConfig::resolution_m`] and tiles of [`GlobalMapConfig::tile_cells`] cells keyed by
//! integer [`TileKey`]s. The warp uses the planar part of `world_from_ego` ([`Pose::to_bev`]):
//! x, y and yaw; roll, pitch and height are dropped, as the local map is a map of the ground.
//!
//! Update, per observed cell and class: `l = clamp(l + logit(p) - l_prior, min, max)` with
//! OctoMap-style bounds, plus an observation count. Cells outside a local map's footprint do
//! not change; an unobserved cell holds its prior.
//!
//! The input is a borrowed [`LocalMapView`]; an engine [`LocalMap`](crate::local_map::LocalMap)
//! converts with `(&local_map).into()`.
//!
//! ```no_run
//! # use lidar2map::global_map::{GlobalMap, GlobalMapConfig, LocalMapView};
//! # use lidar2map::{GridSpec, pose::Pose};
//! # fn main() -> lidar2map::Result<()> {
//! let grid = GridSpec::MAP_SETTING;
//! let probabilities = vec![0.25f32; 4 * grid.cells()]; // from the engine, [4, 200, 400]
//! let mut map = GlobalMap::new(GlobalMapConfig::map_setting())?;
//! let world_from_ego = Pose::from_translation_quaternion([411.3, 1180.9, 0.0], [0.3, 0.0, 0.0, 0.95])?;
//! map.integrate(LocalMapView::new(&grid, 4, &probabilities)?, &world_from_ego)?;
//! map.save(std::path::Path::new("out/map"))?;
//! # Ok(()) }
//! ```

mod config;
mod fusion;
mod kernel;
#[cfg(target_arch = "x86_64")]
mod kernel_avx2;
mod lru;
mod query;
#[cfg(feature = "render")]
mod render;
mod store;
mod tile;
mod warp;

#[cfg(test)]
mod test_support;

use std::collections::{HashMap, HashSet};

use rayon::prelude::*;

pub use config::{GlobalMapConfig, Storage, MAX_TILE_CELLS};
pub use fusion::{logit, sigmoid, PROBABILITY_EPS};
pub use lru::TileBudget;
pub use query::{CellEstimate, Raster, WorldRect, MAX_RASTER_CELLS, UNOBSERVED_LABEL};
#[cfg(feature = "render")]
pub use render::RenderInfo;
pub use store::{
    LoadOptions, LoadedMap, SaveReport, TileProblem, MANIFEST_FILE, MAP_FORMAT, MAP_FORMAT_VERSION,
};
pub use tile::TileKey;
pub use warp::LocalMapView;

use crate::error::{Error, Result};
use crate::pose::Pose;
use fusion::Update;
use lru::{Place, Tiles};
use tile::{Tile, TileShape};
use warp::{TilePlan, WarpPlan};

/// What one [`GlobalMap::integrate`] changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IntegrateStats {
    /// Tiles with at least one observed cell.
    pub tiles: usize,
    /// World cells updated.
    pub cells: usize,
}

/// A tiled world-frame semantic map fused from local maps.
#[derive(Debug)]
pub struct GlobalMap {
    config: GlobalMapConfig,
    update: Update,
    tiles: Tiles,
    trajectory: Vec<Pose>,
    generation: u64,
    /// The current local map as `[cells, classes]` (reused between integrations).
    interleaved: Vec<f32>,
}

impl GlobalMap {
    /// An empty map (every cell at its prior), all tiles in memory.
    pub fn new(config: GlobalMapConfig) -> Result<Self> {
        config.validate()?;
        let prior_log_odds = config.prior_log_odds();
        let shape =
            TileShape { tile_cells: config.tile_cells, classes: config.classes(), storage: config.storage };
        Ok(GlobalMap {
            update: Update {
                prior_log_odds: prior_log_odds.clone(),
                prior_row: prior_log_odds.repeat(config.tile_cells),
                min: config.log_odds_min,
                max: config.log_odds_max,
            },
            tiles: Tiles::new(shape, prior_log_odds),
            config,
            trajectory: Vec::new(),
            generation: 0,
            interleaved: Vec::new(),
        })
    }

    /// Bounds the tiles held in memory; least recently used tiles beyond the budget go to
    /// `budget.spill_dir` (or are dropped when unchanged since the last save or load, being
    /// in the map directory already). `None` lifts the bound.
    pub fn set_tile_budget(&mut self, budget: Option<TileBudget>) -> Result<()> {
        self.tiles.set_budget(budget)
    }

    /// The settings.
    pub fn config(&self) -> &GlobalMapConfig {
        &self.config
    }

    /// The `world_from_ego` pose of every integrated local map, in order.
    pub fn trajectory(&self) -> &[Pose] {
        &self.trajectory
    }

    /// Number of tiles (resident or not).
    pub fn tile_count(&self) -> usize {
        self.tiles.entries.len()
    }

    /// Number of tiles in memory.
    pub fn resident_tile_count(&self) -> usize {
        self.tiles.resident_count()
    }

    /// Memory held by resident tiles, bytes (log-odds and counts).
    pub fn resident_bytes(&self) -> usize {
        self.tiles.resident_count() * self.tiles.shape.memory_bytes()
    }

    /// The keys of all tiles, sorted.
    pub fn tile_keys(&self) -> Vec<TileKey> {
        let mut keys: Vec<TileKey> = self.tiles.entries.keys().copied().collect();
        keys.sort();
        keys
    }

    /// The number of the last save or load (0 for a map never saved).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Warps `local` (ego frame) into the world with `world_from_ego` and fuses it into the
    /// tiles it covers, in parallel over tiles; records the pose in the trajectory.
    ///
    /// # Shapes
    /// `local.probabilities`: `[classes, rows, cols]` on `local.grid`, with `classes` equal to
    /// the map's.
    pub fn integrate(&mut self, local: LocalMapView<'_>, world_from_ego: &Pose) -> Result<IntegrateStats> {
        local.validate()?;
        if local.classes != self.config.classes() {
            return Err(Error::InvalidArgument(format!(
                "local map: classes: expected {} (the global map's), found {}",
                self.config.classes(),
                local.classes
            )));
        }
        let bev = world_from_ego.to_bev();
        if ![bev.x_m, bev.y_m, bev.yaw_rad].iter().all(|v| v.is_finite()) {
            return Err(Error::InvalidArgument(format!("world_from_ego: not finite: {bev:?}")));
        }
        let plan = WarpPlan::new(
            local.grid,
            &bev,
            self.config.resolution_m,
            self.config.tile_cells,
            self.config.max_range_m,
        )?;
        let stats = IntegrateStats { tiles: plan.tiles.len(), cells: plan.cells() };
        let chunk = self.tiles.max_resident().min(plan.tiles.len()).max(1);
        kernel::interleave_classes(local.probabilities, local.classes, &mut self.interleaved);
        for tile_plans in plan.tiles.chunks(chunk) {
            self.fuse_chunk(&plan, tile_plans)?;
        }
        self.trajectory.push(*world_from_ego);
        Ok(stats)
    }

    fn fuse_chunk(&mut self, plan: &WarpPlan, tile_plans: &[TilePlan]) -> Result<()> {
        let keys: Vec<TileKey> = tile_plans.iter().map(|t| t.key).collect();
        self.tiles.ensure_resident(&keys)?;
        let by_key: HashMap<TileKey, &TilePlan> = tile_plans.iter().map(|t| (t.key, t)).collect();
        let mut work: Vec<(&TilePlan, &mut Tile)> = self
            .tiles
            .entries
            .iter_mut()
            .filter_map(|(k, e)| match (&mut e.place, by_key.get(k)) {
                (Place::Resident(t), Some(p)) => Some((*p, t.as_mut())),
                _ => None,
            })
            .collect();
        if work.len() != tile_plans.len() {
            return Err(Error::Internal(format!("{} of {} tiles resident", work.len(), tile_plans.len())));
        }
        let n = self.config.tile_cells;
        let (update, interleaved) = (&self.update, &self.interleaved);
        let fuse_tile = |(tile_plan, tile): &mut (&TilePlan, &mut Tile)| {
            kernel::fuse_tile(plan, tile_plan, interleaved, update, tile, n);
        };
        if work.len() == 1 {
            work.iter_mut().for_each(fuse_tile);
        } else {
            work.par_iter_mut().for_each(fuse_tile);
        }
        for key in keys {
            self.tiles.touch_dirty(key);
        }
        self.tiles.evict_over_budget(&HashSet::new())
    }

    /// The world cell index holding a world point, or an error for non-finite or far points.
    fn cell_index(&self, x_in_world_m: f64, y_in_world_m: f64) -> Result<(i64, i64)> {
        let res = self.config.resolution_m;
        let limit = i32::MAX as f64 * self.config.tile_cells as f64;
        let (gx, gy) = ((x_in_world_m / res).floor(), (y_in_world_m / res).floor());
        if !(gx.abs() < limit && gy.abs() < limit) {
            return Err(Error::InvalidArgument(format!(
                "world point ({x_in_world_m}, {y_in_world_m}) m is not finite or outside the map's index range"
            )));
        }
        Ok((gx as i64, gy as i64))
    }

    /// Splits a world cell index into its tile and the flat cell index inside it.
    fn tile_and_cell(&self, gx: i64, gy: i64) -> (TileKey, usize) {
        let n = self.config.tile_cells as i64;
        let key = TileKey { tx: gx.div_euclid(n) as i32, ty: gy.div_euclid(n) as i32 };
        (key, (gy.rem_euclid(n) * n + gx.rem_euclid(n)) as usize)
    }

    /// The tile as resident or read from disk; `None` when the map has none.
    fn read_tile(&self, key: TileKey) -> Result<Option<std::borrow::Cow<'_, Tile>>> {
        self.tiles.read(key)
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.config.classes()
    }

    #[cfg(test)]
    pub(crate) fn tile_for_tests(&self, key: TileKey) -> Option<Tile> {
        self.read_tile(key).ok().flatten().map(|t| t.into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridSpec;

    #[test]
    fn bad_local_maps_and_poses_are_typed_errors() {
        let mut map = GlobalMap::new(GlobalMapConfig::map_setting()).unwrap();
        let grid = GridSpec::MAP_SETTING;
        let p = vec![0.25f32; 4 * grid.cells()];
        let e = LocalMapView::new(&grid, 4, &p[1..]).unwrap_err();
        assert!(e.to_string().contains("probabilities: expected classes x rows x cols"), "{e}");
        let e = map.integrate(
            LocalMapView { grid: &grid, classes: 2, probabilities: &p[..2 * grid.cells()] },
            &Pose::identity(),
        );
        assert!(e.unwrap_err().to_string().contains("classes: expected 4"));
        let tiny = GridSpec { x_max_m: -29.85, ..grid };
        let e = LocalMapView::new(&tiny, 4, &p[..4 * tiny.cells()]).unwrap_err();
        assert!(e.to_string().contains("at least 2 x 2"), "{e}");
        let far = Pose::from_xy_yaw(1e12, 0.0, 0.0);
        let e = map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &far).unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::InvalidArgument);
        assert!(map.cell_at(f64::NAN, 0.0).is_err());
        assert_eq!(map.tile_count(), 0);
        assert!(map.trajectory().is_empty());
    }

    /// Memory per km of driving with f16 storage: a straight 1 km drive (a keyframe every 5 m,
    /// 2 Hz at 36 km/h) along x and along the diagonal.
    #[test]
    fn memory_per_km_with_f16_storage() {
        let grid = GridSpec::MAP_SETTING;
        let p = vec![0.25f32; 4 * grid.cells()];
        for (name, heading) in [("along x", 0.0f64), ("diagonal", std::f64::consts::FRAC_PI_4)] {
            let mut map = GlobalMap::new(GlobalMapConfig::map_setting()).unwrap();
            for k in 0..=200 {
                let s = k as f64 * 5.0;
                let pose = Pose::from_xy_yaw(1000.0 + s * heading.cos(), 2000.0 + s * heading.sin(), heading);
                map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &pose).unwrap();
            }
            let per_tile = 256 * 256 * (4 * 2 + 2);
            assert_eq!(map.resident_bytes(), map.tile_count() * per_tile);
            let mib = map.resident_bytes() as f64 / (1024.0 * 1024.0);
            println!("1 km {name}: {} tiles of 38.4 m, {mib:.1} MiB with f16", map.tile_count());
            // The footprint sweeps 1060 m x 30 m (or its diagonal); tiles add the edges.
            assert!(map.tile_count() >= 56 && mib < 45.0, "{name}: {} tiles, {mib} MiB", map.tile_count());
        }
    }
}
