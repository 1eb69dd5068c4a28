//! Map ground truth rasterised in the HDMapNet convention.
//!
//! Input: a [`MapGeometry`] in the world frame (dividers, pedestrian-crossing lines, the
//! polygons whose union bounds the road). Output: [`MapLabels`] on a [`GridSpec`] around an
//! ego pose (row = y index from `y_min`, column = x index from `x_min`), or on a world
//! rectangle ([`rasterize_world_rect`]).
//!
//! The steps follow HDMapNet's `VectorizedLocalMap` + `preprocess_map`:
//! 1. map elements move world → ego with the ego's planar pose (position and yaw);
//! 2. dividers and pedestrian-crossing lines are clipped to the patch; boundaries are the
//!    exterior and interior rings of the union of the area polygons, clipped to the patch
//!    shrunk by 0.2 m (so the patch edge itself is never a boundary);
//! 3. every piece is resampled every 1 m (`np.arange(0, length, 1)`: the last partial metre is
//!    dropped, pieces shorter than 1 m vanish);
//! 4. vertices go to cell indices by truncation (`np.int32`) and are drawn as thick polylines
//!    with OpenCV's `thickness` semantics (see [`RasterOptions::thickness_px`]);
//! 5. overlap filter: a class's cells are removed where a higher class, drawn
//!    `thickness + 4` thick, lies (boundary > pedestrian crossing > divider).

use lidar2map::pose::BevPose;
use lidar2map::{Error, GridSpec, Result};

use super::geometry::{clip_polyline, resample_polyline, union_polygons, Point2, Polygon, Polyline, Rect};

/// The map classes of the label raster (0 is background).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MapClass {
    /// Road and lane dividers.
    Divider = 1,
    /// Pedestrian crossings (their two longest edges).
    PedCrossing = 2,
    /// Road boundaries.
    Boundary = 3,
}

impl MapClass {
    /// The three classes in label order.
    pub const ALL: [MapClass; 3] = [MapClass::Divider, MapClass::PedCrossing, MapClass::Boundary];

    /// The class's name as in the paper's tables.
    pub fn name(&self) -> &'static str {
        match self {
            MapClass::Divider => "divider",
            MapClass::PedCrossing => "ped_crossing",
            MapClass::Boundary => "boundary",
        }
    }

    /// Index into [`MapLabels::masks`] (label value minus one).
    pub fn mask_index(&self) -> usize {
        *self as usize - 1
    }
}

/// Vector map elements in one planar frame (the world frame for a dataset's map).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapGeometry {
    /// Divider polylines (nuScenes road_divider + lane_divider; AV2 painted lane marks).
    pub dividers: Vec<Polyline>,
    /// Pedestrian-crossing lines (nuScenes: two longest edges of each polygon; AV2: edge1/edge2).
    pub ped_crossing_lines: Vec<Polyline>,
    /// Polygons whose union's rings are the boundaries (nuScenes road_segment + lane; AV2
    /// drivable areas).
    pub boundary_areas: Vec<Polygon>,
}

/// Rasterisation parameters (HDMapNet's values by default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RasterOptions {
    /// Line thickness as OpenCV's `cv2.polylines(thickness=…)`, in cells; HDMapNet uses 5.
    /// OpenCV draws a band of half-width `(thickness + 1) / 2` cells around the line through
    /// the vertex cells, so 5 gives lines 7 cells across (1.05 m at 0.15 m), 9 gives 11.
    pub thickness_px: u32,
    /// Extra thickness of the overlap filter's dilation (HDMapNet: 4, i.e. 9 for lines of 5).
    pub filter_extra_px: u32,
    /// Resampling step along every line, metres (HDMapNet: 1 m).
    pub sample_step_m: f64,
    /// Margin by which the patch shrinks before boundaries are clipped, metres (HDMapNet: 0.2).
    pub boundary_margin_m: f64,
}

impl Default for RasterOptions {
    fn default() -> Self {
        RasterOptions { thickness_px: 5, filter_extra_px: 4, sample_step_m: 1.0, boundary_margin_m: 0.2 }
    }
}

/// Width in cells of a line OpenCV draws with `thickness` (see [`RasterOptions::thickness_px`]).
fn opencv_width_cells(thickness: u32) -> u32 {
    if thickness <= 1 {
        1
    } else {
        2 * thickness.div_ceil(2) + 1
    }
}

/// The smallest thickness whose drawn width is nearest to `width_m` at `resolution_m`.
fn thickness_for_width(width_m: f64, resolution_m: f64) -> u32 {
    let error = |t: u32| (f64::from(opencv_width_cells(t)) * resolution_m - width_m).abs();
    (1..=64u32).fold(1, |best, t| if error(t) < error(best) - 1e-9 { t } else { best })
}

impl RasterOptions {
    /// HDMapNet's line widths kept in metres at another grid resolution: its lines are 7 cells
    /// (1.05 m) and its overlap filter 11 cells (1.65 m) at 0.15 m; at `resolution_m` the
    /// thicknesses whose drawn widths are nearest to those are used (at 0.15 m exactly the
    /// default 5 and 4; at 0.3 m 3-cell lines and a 5-cell filter; at 0.5 m 3 and 3). A line
    /// width fixed in cells would make the lines of a coarse grid metres wide.
    pub fn for_resolution(resolution_m: f32) -> Self {
        let res = f64::from(resolution_m);
        let d = RasterOptions::default();
        if !(res.is_finite() && res > 0.0) {
            return d;
        }
        let line = thickness_for_width(0.15 * f64::from(opencv_width_cells(d.thickness_px)), res);
        let filter = thickness_for_width(
            0.15 * f64::from(opencv_width_cells(d.thickness_px + d.filter_extra_px)),
            res,
        );
        RasterOptions { thickness_px: line, filter_extra_px: filter.saturating_sub(line), ..d }
    }
}

/// Map ground truth on a grid.
#[derive(Clone, Debug, PartialEq)]
pub struct MapLabels {
    /// Number of rows (y cells).
    pub rows: usize,
    /// Number of columns (x cells).
    pub cols: usize,
    /// Label per cell, row-major `[rows, cols]`: 0 background, 1 divider, 2 pedestrian
    /// crossing, 3 boundary.
    pub labels: Vec<u8>,
    /// Per-class masks after the overlap filter, row-major `[rows, cols]`, 0 or 1, in
    /// [`MapClass::ALL`] order. They are disjoint; `labels` is their union.
    pub masks: [Vec<u8>; 3],
}

impl MapLabels {
    /// The mask of one class.
    pub fn mask(&self, class: MapClass) -> &[u8] {
        &self.masks[class.mask_index()]
    }

    /// Number of cells carrying `class`.
    pub fn count(&self, class: MapClass) -> usize {
        self.mask(class).iter().filter(|&&v| v != 0).count()
    }

    /// The label at (row, col), or `None` outside the grid.
    pub fn label_at(&self, row: usize, col: usize) -> Option<u8> {
        if row < self.rows && col < self.cols {
            self.labels.get(row * self.cols + col).copied()
        } else {
            None
        }
    }
}

/// Map lines in the grid's frame after clipping and resampling: what gets drawn.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LocalMapLines {
    /// Resampled divider pieces.
    pub dividers: Vec<Polyline>,
    /// Resampled pedestrian-crossing pieces.
    pub ped_crossing_lines: Vec<Polyline>,
    /// Resampled boundary pieces.
    pub boundaries: Vec<Polyline>,
}

impl LocalMapLines {
    /// The lines of one class.
    pub fn of(&self, class: MapClass) -> &[Polyline] {
        match class {
            MapClass::Divider => &self.dividers,
            MapClass::PedCrossing => &self.ped_crossing_lines,
            MapClass::Boundary => &self.boundaries,
        }
    }
}

fn grid_rect(grid: &GridSpec) -> Rect {
    Rect {
        x_min: f64::from(grid.x_min_m),
        y_min: f64::from(grid.y_min_m),
        x_max: f64::from(grid.x_max_m),
        y_max: f64::from(grid.y_max_m),
    }
}

/// The world-frame bounding box of the grid placed at `world_from_ego`.
fn world_bounds(grid: &GridSpec, world_from_ego: &BevPose) -> Rect {
    let r = grid_rect(grid);
    let corners: Vec<Point2> =
        [[r.x_min, r.y_min], [r.x_max, r.y_min], [r.x_max, r.y_max], [r.x_min, r.y_max]]
            .iter()
            .map(|c| {
                let (x, y) = world_from_ego.ego_to_world(c[0], c[1]);
                [x, y]
            })
            .collect();
    Rect::bounding(&corners).unwrap_or(r)
}

fn check_options(grid: &GridSpec, opts: &RasterOptions) -> Result<()> {
    grid.validate()?;
    if opts.thickness_px == 0 || opts.thickness_px > 1000 {
        return Err(Error::InvalidArgument(format!(
            "raster thickness_px must be in 1..=1000, found {}",
            opts.thickness_px
        )));
    }
    if !(opts.sample_step_m > 0.0 && opts.sample_step_m.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "raster sample_step_m must be > 0, found {}",
            opts.sample_step_m
        )));
    }
    if !(opts.boundary_margin_m >= 0.0 && opts.boundary_margin_m.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "raster boundary_margin_m must be >= 0, found {}",
            opts.boundary_margin_m
        )));
    }
    Ok(())
}

/// Steps 1–3: the map's lines in the ego frame of `world_from_ego`, clipped to `grid` and
/// resampled. Pieces with fewer than two resampled points are dropped (as HDMapNet's
/// `pts_num >= 2`).
pub fn local_map_lines(
    map: &MapGeometry,
    world_from_ego: &BevPose,
    grid: &GridSpec,
    opts: &RasterOptions,
) -> Result<LocalMapLines> {
    check_options(grid, opts)?;
    let patch = grid_rect(grid);
    let bounds = world_bounds(grid, world_from_ego);
    let to_ego = |p: Point2| -> Point2 {
        let (x, y) = world_from_ego.world_to_ego(p[0], p[1]);
        [x, y]
    };
    let near = |pts: &[Point2]| Rect::bounding(pts).is_some_and(|b| b.intersects(&bounds));
    let step = opts.sample_step_m;
    let finish = |pieces: Vec<Polyline>, out: &mut Vec<Polyline>| {
        for piece in pieces {
            let pts = resample_polyline(&piece, step);
            if pts.len() >= 2 {
                out.push(pts);
            }
        }
    };

    let mut lines = LocalMapLines::default();
    for line in map.dividers.iter().filter(|l| near(l)) {
        let ego: Polyline = line.iter().map(|&p| to_ego(p)).collect();
        finish(clip_polyline(&ego, &patch, false), &mut lines.dividers);
    }
    for line in map.ped_crossing_lines.iter().filter(|l| near(l)) {
        let ego: Polyline = line.iter().map(|&p| to_ego(p)).collect();
        finish(clip_polyline(&ego, &patch, false), &mut lines.ped_crossing_lines);
    }
    let areas: Vec<Polygon> =
        map.boundary_areas.iter().filter(|p| near(&p.exterior)).map(|p| p.map_points(to_ego)).collect();
    let shrunk = patch.shrunk(opts.boundary_margin_m);
    for poly in union_polygons(&areas) {
        // HDMapNet orients exteriors clockwise and holes counter-clockwise before clipping;
        // the orientation decides where each ring's resampling starts and runs.
        let mut exterior = poly.exterior;
        exterior.reverse();
        finish(clip_polyline(&exterior, &shrunk, true), &mut lines.boundaries);
        for mut hole in poly.holes {
            hole.reverse();
            finish(clip_polyline(&hole, &shrunk, true), &mut lines.boundaries);
        }
    }
    Ok(lines)
}

/// Draws a polyline with OpenCV-like thickness into a `[rows, cols]` mask: every cell whose
/// centre lies closer than `half_width + 0.5` cells to a segment between consecutive vertex
/// cells is set. `vertices` are (col, row) cell indices (may lie outside the grid).
fn draw_polyline(mask: &mut [u8], rows: usize, cols: usize, vertices: &[[i64; 2]], thickness_px: u32) {
    // OpenCV: half-width (thickness + 1) / 2 for thick lines, a one-cell line for thickness 1.
    let half = if thickness_px <= 1 { 0 } else { i64::from(thickness_px.div_ceil(2)) };
    let reach = half as f64 + 0.5;
    let reach2 = reach * reach;
    let draw_segment = |mask: &mut [u8], p: [i64; 2], q: [i64; 2]| {
        let c0 = (p[0].min(q[0]) - half).max(0);
        let c1 = (p[0].max(q[0]) + half).min(cols as i64 - 1);
        let r0 = (p[1].min(q[1]) - half).max(0);
        let r1 = (p[1].max(q[1]) + half).min(rows as i64 - 1);
        if c0 > c1 || r0 > r1 {
            return;
        }
        let (px, py) = (p[0] as f64, p[1] as f64);
        let (dx, dy) = ((q[0] - p[0]) as f64, (q[1] - p[1]) as f64);
        let len2 = dx * dx + dy * dy;
        for r in r0..=r1 {
            for c in c0..=c1 {
                let (ex, ey) = (c as f64 - px, r as f64 - py);
                let t = if len2 > 0.0 { ((ex * dx + ey * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let (fx, fy) = (ex - t * dx, ey - t * dy);
                if fx * fx + fy * fy < reach2 {
                    mask[r as usize * cols + c as usize] = 1;
                }
            }
        }
    };
    match vertices {
        [] => {}
        [only] => draw_segment(mask, *only, *only),
        _ => {
            for w in vertices.windows(2) {
                draw_segment(mask, w[0], w[1]);
            }
        }
    }
}

/// The cell (col, row) of a grid-frame point, by truncation toward zero as HDMapNet's
/// `np.asarray(coords, np.int32)`.
fn vertex_cell(grid: &GridSpec, p: Point2) -> [i64; 2] {
    let res = f64::from(grid.resolution_m);
    [((p[0] - f64::from(grid.x_min_m)) / res) as i64, ((p[1] - f64::from(grid.y_min_m)) / res) as i64]
}

fn draw_class(lines: &[Polyline], grid: &GridSpec, thickness_px: u32) -> Vec<u8> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let mut mask = vec![0u8; rows * cols];
    for line in lines {
        let vertices: Vec<[i64; 2]> = line.iter().map(|&p| vertex_cell(grid, p)).collect();
        draw_polyline(&mut mask, rows, cols, &vertices, thickness_px);
    }
    mask
}

/// Steps 4–5: draws already clipped and resampled lines (in the grid's frame) and applies the
/// overlap filter.
pub fn rasterize_lines(lines: &LocalMapLines, grid: &GridSpec, opts: &RasterOptions) -> Result<MapLabels> {
    check_options(grid, opts)?;
    let (rows, cols) = (grid.rows(), grid.cols());
    let mut masks: [Vec<u8>; 3] = MapClass::ALL.map(|c| draw_class(lines.of(c), grid, opts.thickness_px));
    let filter_thickness = opts.thickness_px + opts.filter_extra_px;
    // Highest class first: its dilated lines clear every lower class.
    for higher in (1..MapClass::ALL.len()).rev() {
        let filter = draw_class(lines.of(MapClass::ALL[higher]), grid, filter_thickness);
        for lower in masks.iter_mut().take(higher) {
            for (cell, f) in lower.iter_mut().zip(&filter) {
                if *f != 0 {
                    *cell = 0;
                }
            }
        }
    }
    let mut labels = vec![0u8; rows * cols];
    for class in MapClass::ALL {
        for (label, m) in labels.iter_mut().zip(&masks[class.mask_index()]) {
            if *m != 0 {
                *label = class as u8;
            }
        }
    }
    Ok(MapLabels { rows, cols, labels, masks })
}

/// The map ground truth of one ego pose on `grid` (HDMapNet's local patch).
///
/// # Shapes
/// - output `labels` and each mask: `[grid.rows(), grid.cols()]`, row-major.
pub fn rasterize_ego_patch(
    map: &MapGeometry,
    world_from_ego: &BevPose,
    grid: &GridSpec,
    opts: &RasterOptions,
) -> Result<MapLabels> {
    let lines = local_map_lines(map, world_from_ego, grid, opts)?;
    rasterize_lines(&lines, grid, opts)
}

/// The grid and its placement for a world-frame rectangle: the grid is centred on the
/// rectangle's centre with yaw 0 (rows along world y, columns along world x) and covers the
/// rectangle, rounded up to whole cells.
pub fn world_rect_grid(rect: &Rect, resolution_m: f32) -> Result<(GridSpec, BevPose)> {
    let res = f64::from(resolution_m);
    let (w, h) = (rect.x_max - rect.x_min, rect.y_max - rect.y_min);
    if !(res > 0.0 && w > 0.0 && h > 0.0 && w.is_finite() && h.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "world rectangle {rect:?} at {resolution_m} m must be non-empty with a positive resolution"
        )));
    }
    // Whole cells covering the rectangle; a side that is a whole number of cells up to
    // rounding (e.g. a rectangle snapped to the cell grid) is not widened by one.
    let cells = |len: f64| {
        let n = len / res;
        if (n - n.round()).abs() < 1e-6 {
            n.round()
        } else {
            n.ceil()
        }
    };
    let (cols, rows) = (cells(w), cells(h));
    if cols * rows > 400e6 {
        return Err(Error::InvalidArgument(format!(
            "world rectangle {rect:?} at {resolution_m} m is too large"
        )));
    }
    let (half_w, half_h) = ((cols * res / 2.0) as f32, (rows * res / 2.0) as f32);
    let grid = GridSpec {
        x_min_m: -half_w,
        x_max_m: half_w,
        y_min_m: -half_h,
        y_max_m: half_h,
        z_min_m: -10.0,
        z_max_m: 10.0,
        resolution_m,
    };
    let centre =
        BevPose { x_m: 0.5 * (rect.x_min + rect.x_max), y_m: 0.5 * (rect.y_min + rect.y_max), yaw_rad: 0.0 };
    Ok((grid, centre))
}

/// The map ground truth of a world-frame rectangle (for a scene's global map): see
/// [`world_rect_grid`] for the placement; cell (row, col) covers world
/// `(centre.x + x_min + col * res, centre.y + y_min + row * res)`.
///
/// # Shapes
/// - output `labels` and each mask: `[grid.rows(), grid.cols()]`, row-major.
pub fn rasterize_world_rect(
    map: &MapGeometry,
    rect: &Rect,
    resolution_m: f32,
    opts: &RasterOptions,
) -> Result<(MapLabels, GridSpec, BevPose)> {
    let (grid, centre) = world_rect_grid(rect, resolution_m)?;
    let labels = rasterize_ego_patch(map, &centre, &grid, opts)?;
    Ok((labels, grid, centre))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_grid() -> GridSpec {
        // 20 m x 10 m at 0.5 m: 20 rows x 40 cols.
        GridSpec {
            x_min_m: -10.0,
            x_max_m: 10.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            z_min_m: -10.0,
            z_max_m: 10.0,
            resolution_m: 0.5,
        }
    }

    #[test]
    fn line_widths_keep_their_metres_at_other_resolutions() {
        assert_eq!(RasterOptions::for_resolution(0.15), RasterOptions::default());
        let at = |r: f32| {
            let o = RasterOptions::for_resolution(r);
            (opencv_width_cells(o.thickness_px), opencv_width_cells(o.thickness_px + o.filter_extra_px))
        };
        assert_eq!(at(0.3), (3, 5));
        assert_eq!(at(0.5), (3, 3));
        assert_eq!(at(0.25), (5, 7));
        assert_eq!(RasterOptions::for_resolution(f32::NAN), RasterOptions::default());
    }

    #[test]
    fn thickness_matches_opencv_widths() {
        // A horizontal line through row 10, cols 5..=30: OpenCV thickness 5 covers rows 7..=13
        // and cols 2..=33 (round caps of radius 3); thickness 9 covers rows 5..=15.
        for (t, half) in [(5u32, 3usize), (9, 5), (2, 1), (3, 2)] {
            let (rows, cols) = (20, 40);
            let mut m = vec![0u8; rows * cols];
            draw_polyline(&mut m, rows, cols, &[[5, 10], [30, 10]], t);
            let col_cells: Vec<usize> = (0..rows).filter(|r| m[r * cols + 20] != 0).collect();
            assert_eq!(col_cells, (10 - half..=10 + half).collect::<Vec<_>>(), "thickness {t}");
            let row_cells: Vec<usize> = (0..cols).filter(|c| m[10 * cols + c] != 0).collect();
            assert_eq!(row_cells, (5 - half..=30 + half).collect::<Vec<_>>(), "thickness {t}");
        }
    }

    #[test]
    fn ego_rotation_and_offset_place_lines() {
        // Ego at (100, 50) heading +y (yaw 90°): a world line along x at y = 52 is 2 m ahead
        // of the ego, i.e. ego x = 2 everywhere, across the whole ego y range.
        let map = MapGeometry { dividers: vec![vec![[90.0, 52.0], [110.0, 52.0]]], ..Default::default() };
        let pose = BevPose { x_m: 100.0, y_m: 50.0, yaw_rad: std::f64::consts::FRAC_PI_2 };
        let lines = local_map_lines(&map, &pose, &small_grid(), &RasterOptions::default()).unwrap();
        assert_eq!(lines.dividers.len(), 1);
        for p in &lines.dividers[0] {
            assert!((p[0] - 2.0).abs() < 1e-9, "{p:?}");
        }
    }
}
