//! Warping a local map (ego frame) into the world tiles by inverse mapping.
//!
//! For every world cell whose centre falls inside the local map's footprint, the centre is
//! mapped into the ego frame with the BEV pose and the local probabilities are sampled there
//! bilinearly (edge-clamped within the footprint's outer half cell). Per tile row the
//! footprint is one contiguous span of cells (the footprint is convex), found analytically;
//! along a span the ego coordinates advance by a constant step, so each cell costs two
//! multiply-adds to locate.

use super::tile::TileKey;
use crate::error::{Error, Result};
use crate::grid::GridSpec;
use crate::pose::BevPose;

/// A borrowed local map: class probabilities on an ego-frame grid, the input of
/// [`super::GlobalMap::integrate`].
///
/// # Shapes
/// `probabilities`: `[classes, grid.rows(), grid.cols()]`, row-major, flat index
/// `class * rows * cols + row * cols + col` (the [`GridSpec`] layout: row along ego y, col
/// along ego x), values in [0, 1] (softmax output).
#[derive(Clone, Copy, Debug)]
pub struct LocalMapView<'a> {
    /// The ego-frame grid of the local map.
    pub grid: &'a GridSpec,
    /// Number of classes.
    pub classes: usize,
    /// Class probabilities, `[classes, rows, cols]`.
    pub probabilities: &'a [f32],
}

impl<'a> LocalMapView<'a> {
    /// A view over `probabilities` (`[classes, rows, cols]`), checked for shape.
    pub fn new(grid: &'a GridSpec, classes: usize, probabilities: &'a [f32]) -> Result<Self> {
        let view = LocalMapView { grid, classes, probabilities };
        view.validate()?;
        Ok(view)
    }

    /// Checks the grid (at least 2 x 2 cells) and the length of `probabilities`.
    pub fn validate(&self) -> Result<()> {
        self.grid.validate()?;
        let (rows, cols) = (self.grid.rows(), self.grid.cols());
        if rows < 2 || cols < 2 {
            return Err(Error::InvalidArgument(format!(
                "local map: grid: expected at least 2 x 2 cells, found {rows} x {cols}"
            )));
        }
        let expected = self.classes.checked_mul(rows * cols);
        if self.classes == 0 || expected != Some(self.probabilities.len()) {
            return Err(Error::InvalidArgument(format!(
                "local map: probabilities: expected classes x rows x cols = {} x {rows} x {cols} values, found {}",
                self.classes,
                self.probabilities.len()
            )));
        }
        Ok(())
    }
}

impl<'a> From<&'a crate::local_map::LocalMap> for LocalMapView<'a> {
    fn from(map: &'a crate::local_map::LocalMap) -> Self {
        LocalMapView { grid: map.grid(), classes: map.classes(), probabilities: map.probabilities() }
    }
}

/// The footprint of a local map in one row of a tile: cells `start .. start + len`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RowSpan {
    /// Tile row.
    pub(crate) row: u32,
    /// First tile column of the span.
    pub(crate) start: u32,
    /// Number of cells.
    pub(crate) len: u32,
    /// Local continuous column (0 = centre of local column 0) of this row's column 0.
    pub(crate) fx_at_col0: f32,
    /// Local continuous row of this row's column 0.
    pub(crate) fy_at_col0: f32,
}

/// The part of a warp that falls into one tile.
#[derive(Clone, Debug)]
pub(crate) struct TilePlan {
    pub(crate) key: TileKey,
    pub(crate) spans: Vec<RowSpan>,
}

/// Where every world cell of the footprint samples the local map.
#[derive(Clone, Debug)]
pub(crate) struct WarpPlan {
    /// Step of the local continuous column per world column.
    pub(crate) dfx_per_col: f32,
    /// Step of the local continuous row per world column.
    pub(crate) dfy_per_col: f32,
    /// Local grid size.
    pub(crate) local_rows: usize,
    pub(crate) local_cols: usize,
    /// Tiles with at least one observed cell.
    pub(crate) tiles: Vec<TilePlan>,
}

impl WarpPlan {
    /// Plans the warp of a local map on `grid` taken at `world_from_ego` (BEV) into world cells
    /// of `resolution_m`, tiles of `tile_cells`; with `max_range_m`, only world cells whose
    /// centres lie within that distance of the ego origin (a disc, so each row's part is still
    /// one span).
    pub(crate) fn new(
        grid: &GridSpec,
        world_from_ego: &BevPose,
        resolution_m: f64,
        tile_cells: usize,
        max_range_m: Option<f64>,
    ) -> Result<Self> {
        let (rows, cols) = (grid.rows(), grid.cols());
        let local_res = grid.resolution_m as f64;
        let (x_min, y_min) = (grid.x_min_m as f64, grid.y_min_m as f64);
        let (sin, cos) = world_from_ego.yaw_rad.sin_cos();
        // World AABB of the footprint.
        let corners = [
            (x_min, y_min),
            (grid.x_max_m as f64, y_min),
            (x_min, grid.y_max_m as f64),
            (grid.x_max_m as f64, grid.y_max_m as f64),
        ]
        .map(|(x, y)| world_from_ego.ego_to_world(x, y));
        let (mut wx_min, mut wx_max, mut wy_min, mut wy_max) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (x, y) in corners {
            wx_min = wx_min.min(x);
            wx_max = wx_max.max(x);
            wy_min = wy_min.min(y);
            wy_max = wy_max.max(y);
        }
        let n = tile_cells as i64;
        let tile_of = |v: f64| -> Result<i64> {
            let cell = (v / resolution_m).floor();
            if cell.is_nan() || cell.abs() >= (i32::MAX as f64) * n as f64 {
                return Err(Error::InvalidArgument(format!(
                    "pose: world coordinate {v} m is outside the map's tile index range"
                )));
            }
            Ok((cell as i64).div_euclid(n))
        };
        let (tx0, tx1, ty0, ty1) = (tile_of(wx_min)?, tile_of(wx_max)?, tile_of(wy_min)?, tile_of(wy_max)?);

        // Local continuous coordinates: fx = (x_in_ego - x_min) / local_res - 0.5.
        let dfx = cos * resolution_m / local_res;
        let dfy = -sin * resolution_m / local_res;
        let (lo, hi_x, hi_y) = (-0.5f64, cols as f64 - 0.5, rows as f64 - 0.5);
        let (dfx32, dfy32) = (dfx as f32, dfy as f32);
        let inside32 = |fx0: f32, fy0: f32, col: i64| {
            let fx = fx0 + col as f32 * dfx32;
            let fy = fy0 + col as f32 * dfy32;
            fx >= -0.5 && fx < hi_x as f32 && fy >= -0.5 && fy < hi_y as f32
        };
        let mut tiles = Vec::new();
        for ty in ty0..=ty1 {
            for tx in tx0..=tx1 {
                let mut spans = Vec::new();
                for row in 0..n {
                    let x_world = ((tx * n) as f64 + 0.5) * resolution_m;
                    let y_world = ((ty * n + row) as f64 + 0.5) * resolution_m;
                    let (u, v) = world_from_ego.world_to_ego(x_world, y_world);
                    let fx0 = (u - x_min) / local_res - 0.5;
                    let fy0 = (v - y_min) / local_res - 0.5;
                    // Columns where lo <= f0 + d * col < hi, for both coordinates.
                    let mut range = (f64::NEG_INFINITY, f64::INFINITY);
                    for (f0, d, hi) in [(fx0, dfx, hi_x), (fy0, dfy, hi_y)] {
                        if d.abs() < 1e-12 {
                            if !(f0 >= lo && f0 < hi) {
                                range = (1.0, 0.0);
                            }
                        } else {
                            let (a, b) = ((lo - f0) / d, (hi - f0) / d);
                            range = (range.0.max(a.min(b)), range.1.min(a.max(b)));
                        }
                    }
                    if range.0 > range.1 {
                        continue;
                    }
                    // Widen by a cell, then settle the ends with the exact f32 test the
                    // sampler uses.
                    let mut c0 = (range.0.floor() as i64 - 1).max(0);
                    let mut c1 = (range.1.ceil() as i64 + 1).min(n - 1);
                    let (fx0_32, fy0_32) = (fx0 as f32, fy0 as f32);
                    while c0 <= c1 && !inside32(fx0_32, fy0_32, c0) {
                        c0 += 1;
                    }
                    while c1 >= c0 && !inside32(fx0_32, fy0_32, c1) {
                        c1 -= 1;
                    }
                    if let Some(r) = max_range_m {
                        // Centres (x - ego_x)^2 + dy^2 <= r^2: a chord of the disc.
                        let dy = y_world - world_from_ego.y_m;
                        if dy.abs() > r {
                            continue;
                        }
                        let half = (r * r - dy * dy).sqrt();
                        let col_of = |x: f64| x / resolution_m - (tx * n) as f64 - 0.5;
                        c0 = c0.max(col_of(world_from_ego.x_m - half).ceil() as i64);
                        c1 = c1.min(col_of(world_from_ego.x_m + half).floor() as i64);
                    }
                    if c0 <= c1 {
                        spans.push(RowSpan {
                            row: row as u32,
                            start: c0 as u32,
                            len: (c1 - c0 + 1) as u32,
                            fx_at_col0: fx0_32,
                            fy_at_col0: fy0_32,
                        });
                    }
                }
                if !spans.is_empty() {
                    tiles.push(TilePlan { key: TileKey { tx: tx as i32, ty: ty as i32 }, spans });
                }
            }
        }
        Ok(WarpPlan { dfx_per_col: dfx32, dfy_per_col: dfy32, local_rows: rows, local_cols: cols, tiles })
    }

    /// Number of world cells the footprint covers.
    pub(crate) fn cells(&self) -> usize {
        self.tiles.iter().flat_map(|t| &t.spans).map(|s| s.len as usize).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_support::{local_map_from, Rng};
    use super::super::{GlobalMap, GlobalMapConfig, Storage, WorldRect};
    use super::*;
    use crate::pose::Pose;
    use crate::test_data::shared_dir;

    fn f32_map() -> GlobalMap {
        GlobalMap::new(GlobalMapConfig { storage: Storage::F32, ..GlobalMapConfig::map_setting() }).unwrap()
    }

    /// Random probabilities whose logits stay inside the clamp bounds, so one observation
    /// leaves exactly `logit(p)` and the posterior equals the observation.
    fn random_local_map(grid: &GridSpec, seed: u64) -> Vec<f32> {
        let (rows, cols) = (grid.rows(), grid.cols());
        let mut rng = Rng(seed);
        let mut p = vec![0.0f32; 4 * rows * cols];
        for cell in 0..rows * cols {
            let mut sum = 0.0;
            for c in 1..4 {
                let v = 0.15 + 0.13 * rng.uniform() as f32;
                p[c * rows * cols + cell] = v;
                sum += v;
            }
            p[cell] = 1.0 - sum;
        }
        p
    }

    /// World (x, y) of the centre of local cell (r, c) for a pose, computed by hand.
    fn check_cells(map: &GlobalMap, grid: &GridSpec, p: &[f32], world_of: impl Fn(f64, f64) -> (f64, f64)) {
        let (rows, cols) = (grid.rows(), grid.cols());
        let mut worst = 0.0f32;
        for r in 0..rows {
            for c in 0..cols {
                let x = grid.x_min_m as f64 + (c as f64 + 0.5) * grid.resolution_m as f64;
                let y = grid.y_min_m as f64 + (r as f64 + 0.5) * grid.resolution_m as f64;
                let (wx, wy) = world_of(x, y);
                let cell = map.cell_at(wx, wy).unwrap();
                assert_eq!(cell.observations, 1, "cell ({r}, {c}) at world ({wx}, {wy})");
                for k in 0..4 {
                    worst = worst.max((cell.probabilities[k] - p[(k * rows + r) * cols + c]).abs());
                }
            }
        }
        assert!(worst < 1e-4, "worst probability error {worst}");
    }

    #[test]
    fn pure_translation_moves_every_cell_by_the_translation() {
        let grid = GridSpec::MAP_SETTING;
        let p = random_local_map(&grid, 1);
        let mut map = f32_map();
        // A multiple of the cell size: world cells coincide with local cells.
        let (tx, ty) = (22.5, -6.0);
        let stats =
            map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &Pose::from_xy_yaw(tx, ty, 0.0)).unwrap();
        assert_eq!(stats.cells, 400 * 200);
        check_cells(&map, &grid, &p, |x, y| (x + tx, y + ty));
        // Just outside the footprint nothing changed.
        for (x, y) in [(-30.05, 0.0), (30.05, 0.0), (0.0, -15.05), (0.0, 15.05)] {
            assert_eq!(map.cell_at(x + tx, y + ty).unwrap().observations, 0, "({x}, {y})");
        }
    }

    #[test]
    fn a_range_limit_integrates_only_the_disc_around_the_ego() {
        let grid = GridSpec::MAP_SETTING;
        let p = random_local_map(&grid, 5);
        let config = GlobalMapConfig { max_range_m: Some(10.0), ..GlobalMapConfig::map_setting() };
        let mut map = GlobalMap::new(config).unwrap();
        let (ex, ey) = (40.0, -12.0);
        let stats =
            map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &Pose::from_xy_yaw(ex, ey, 0.7)).unwrap();
        // About pi r^2 / res^2 cells (the disc lies inside the 60 m x 30 m footprint).
        let disc = std::f64::consts::PI * 100.0 / (0.15 * 0.15);
        assert!((stats.cells as f64 - disc).abs() < 0.01 * disc, "{} cells vs {disc:.0}", stats.cells);
        for (dx, dy, inside) in
            [(9.8, 0.0, true), (0.0, -9.8, true), (7.0, 7.0, true), (10.3, 0.0, false), (7.4, 7.4, false)]
        {
            let n = map.cell_at(ex + dx, ey + dy).unwrap().observations;
            assert_eq!(n > 0, inside, "({dx}, {dy}) from the ego: {n} observations");
        }
        let bad = GlobalMapConfig { max_range_m: Some(-1.0), ..GlobalMapConfig::map_setting() };
        assert!(bad.validate().unwrap_err().to_string().contains("max_range_m"));
    }

    #[test]
    fn an_engine_local_map_is_a_view() {
        let grid = GridSpec::MAP_SETTING;
        let names: Vec<String> = GlobalMapConfig::map_setting().class_names;
        let logits = local_map_from(&grid, 4, |c, x, _| if (c == 2) == (x > 0.0) { 1.0 } else { 0.0 });
        let local = crate::local_map::LocalMap::from_logits(grid, names, &logits).unwrap();
        let mut map = f32_map();
        map.integrate((&local).into(), &Pose::from_xy_yaw(22.5, -6.0, 0.0)).unwrap();
        let cell = map.cell_at(22.5 + 10.0 + 0.075, -6.0 + 0.075).unwrap();
        let expected = local.probability_at(10.075, 0.075, 2).unwrap();
        assert!((cell.probabilities[2] - expected).abs() < 1e-5, "{} vs {expected}", cell.probabilities[2]);
        assert_eq!(cell.label(), Some(2));
    }

    #[test]
    fn half_cell_translation_averages_neighbours() {
        let grid = GridSpec::MAP_SETTING;
        let p = random_local_map(&grid, 2);
        let mut map = f32_map();
        let (tx, ty) = (22.5 + 0.075, -6.0);
        map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &Pose::from_xy_yaw(tx, ty, 0.0)).unwrap();
        // World cell centre X maps to ego x = X - tx, half-way between local columns c - 1 and c.
        let cols = grid.cols();
        for (r, c) in [(0usize, 1usize), (57, 200), (199, 399), (100, 37)] {
            let x_between = -30.0 + c as f64 * 0.15; // edge between columns c - 1 and c
            let cell = map.cell_at(x_between + tx, -15.0 + (r as f64 + 0.5) * 0.15 + ty).unwrap();
            for k in 0..4 {
                let i = (k * 200 + r) * cols + c;
                let expected = 0.5 * (p[i - 1] + p[i]);
                assert!((cell.probabilities[k] - expected).abs() < 1e-4, "({r}, {c}) class {k}");
            }
        }
    }

    #[test]
    fn yaw_of_90_degrees_turns_forward_into_north() {
        let grid = GridSpec::MAP_SETTING;
        let p = random_local_map(&grid, 3);
        let mut map = f32_map();
        let (tx, ty) = (15.0, 4.5);
        let pose = Pose::from_xy_yaw(tx, ty, std::f64::consts::FRAC_PI_2);
        map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &pose).unwrap();
        // Rotation by +90 degrees: (x, y) -> (-y, x).
        check_cells(&map, &grid, &p, |x, y| (tx - y, ty + x));
        // 25 m ahead of the ego is 25 m north of it; 25 m east of it is not covered (15 m half width).
        assert_eq!(map.cell_at(tx, ty + 25.0).unwrap().observations, 1);
        assert_eq!(map.cell_at(tx + 25.0, ty).unwrap().observations, 0);
    }

    fn matrix(v: &serde_json::Value) -> [[f64; 4]; 4] {
        let mut m = [[0.0; 4]; 4];
        for (r, row) in m.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = v[r][c].as_f64().unwrap();
            }
        }
        m
    }

    /// The probability-weighted centre of `class`'s excess over `floor` within `r_m` of a point.
    fn blob_centre(map: &GlobalMap, class: usize, floor: f32, at: (f64, f64), r_m: f64) -> (f64, f64) {
        let raster = map
            .rasterize(&WorldRect {
                x_min_m: at.0 - r_m,
                y_min_m: at.1 - r_m,
                x_max_m: at.0 + r_m,
                y_max_m: at.1 + r_m,
            })
            .unwrap();
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for row in 0..raster.rows {
            for col in 0..raster.cols {
                let w = (raster.probabilities[(class * raster.rows + row) * raster.cols + col] - floor)
                    .max(0.0) as f64;
                sw += w;
                sx += w * (raster.x_min_m + (col as f64 + 0.5) * raster.resolution_m);
                sy += w * (raster.y_min_m + (row as f64 + 0.5) * raster.resolution_m);
            }
        }
        assert!(sw > 1.0, "no blob of class {class} near {at:?}");
        (sx / sw, sy / sw)
    }

    #[test]
    fn real_nuscenes_ego_pose_and_lidar_extrinsic() {
        // The file carries bare NaN (unknown box velocities), which JSON does not allow.
        let text = std::fs::read_to_string(shared_dir().join("data/nuscenes-sample/info.json")).unwrap();
        let info: serde_json::Value = serde_json::from_str(&text.replace("NaN", "null")).unwrap();
        let sample = &info["data_list"][0];
        let e = matrix(&sample["ego2global"]);
        let l = matrix(&sample["lidar_points"]["lidar2ego"]);
        let world_from_ego = Pose::from_matrix_row_major(&e).unwrap();
        let ego_from_lidar = Pose::from_matrix_row_major(&l).unwrap();

        // The LiDAR's position in the world, by hand: R_e * t_l + t_e.
        let world_from_lidar = world_from_ego.then(&ego_from_lidar);
        let t = world_from_lidar.translation_m();
        for i in 0..3 {
            let by_hand = e[i][0] * l[0][3] + e[i][1] * l[1][3] + e[i][2] * l[2][3] + e[i][3];
            assert!((t[i] - by_hand).abs() < 1e-6, "axis {i}: {} vs {by_hand}", t[i]);
        }

        // Blobs at ego points; expected world position by hand: the matrix applied to (x, y, 0).
        let grid = GridSpec::MAP_SETTING;
        let blobs = [(2usize, 12.0f32, 4.5f32), (3, -20.0, -7.0), (1, l[0][3] as f32, l[1][3] as f32)];
        let p = local_map_from(&grid, 4, |c, x, y| {
            let hit = blobs.iter().find(|b| (x - b.1).hypot(y - b.2) < 0.5);
            match (hit, c) {
                (Some(b), c) if c == b.0 => 0.85,
                (Some(_), _) => 0.05,
                (None, 0) => 0.7,
                (None, _) => 0.1,
            }
        });
        let mut map = f32_map();
        map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &world_from_ego).unwrap();
        assert_eq!(map.trajectory().len(), 1);
        for (class, x, y) in blobs {
            let (x, y) = (x as f64, y as f64);
            let expected = (e[0][0] * x + e[0][1] * y + e[0][3], e[1][0] * x + e[1][1] * y + e[1][3]);
            let found = blob_centre(&map, class, 0.1, expected, 2.0);
            let err = (found.0 - expected.0).hypot(found.1 - expected.1);
            assert!(err < 0.03, "class {class} blob at {found:?}, expected {expected:?} ({err} m)");
            assert_eq!(map.label_at(expected.0, expected.1).unwrap(), Some(class as u8));
        }
    }

    #[test]
    fn warp_into_the_world_and_back_reproduces_the_local_map() {
        let grid = GridSpec::MAP_SETTING;
        // A smooth field (wavelengths 4-9 m) with probabilities in [0.15, 0.35].
        let p = local_map_from(&grid, 4, |c, x, y| {
            let a = 0.1 * (x * 1.3 + y * 0.4).sin();
            let b = 0.1 * (y * 0.9 - x * 0.5).cos();
            [0.25 + a, 0.25 - a, 0.25 + b, 0.25 - b][c]
        });
        for storage in [Storage::F32, Storage::F16] {
            let mut map =
                GlobalMap::new(GlobalMapConfig { storage, ..GlobalMapConfig::map_setting() }).unwrap();
            let pose = Pose::from_translation_quaternion(
                [1234.56, -987.65, 3.2],
                [(0.35f64).cos(), 0.01, -0.02, (0.35f64).sin()],
            )
            .unwrap();
            map.integrate(LocalMapView::new(&grid, 4, &p).unwrap(), &pose).unwrap();
            let back = map.crop_to_ego(&grid, &pose).unwrap();
            let (rows, cols) = (grid.rows(), grid.cols());
            let (mut worst, mut sum, mut n) = (0.0f32, 0.0f64, 0usize);
            for c in 0..4 {
                for r in 2..rows - 2 {
                    for k in 2..cols - 2 {
                        let i = (c * rows + r) * cols + k;
                        let d = (back[i] - p[i]).abs();
                        worst = worst.max(d);
                        sum += d as f64;
                        n += 1;
                    }
                }
            }
            let mean = sum / n as f64;
            // Two bilinear resamplings of a field with curvature ~0.1 * 1.4^2 per m^2 at
            // 0.15 m cells: error ~ 2 * h^2 / 8 * f'' ~ 1.1e-3; f16 adds ~1e-3 in log-odds.
            assert!(mean < 2e-3 && worst < 6e-3, "{storage:?}: mean {mean}, worst {worst}");
        }
    }
}
