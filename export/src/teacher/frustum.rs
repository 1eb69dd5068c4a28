//! Camera geometry and the frustum-point → BEV-cell index of the Lift-Splat camera branch.
//!
//! Every cell `(i, j)` of a camera's feature map and every depth bin `k` is one frustum point:
//! the pixel at the cell's centre, `u = j s + (s - 1) / 2`, `v = i s + (s - 1) / 2` (stride
//! `s`, pixel centres at integer coordinates), lifted to depth `d_k` (the bin centre) along
//! its ray, `p_camera = d_k K⁻¹ [u, v, 1]ᵀ` (depth along the optical axis), then
//! `p_ego = ego_from_camera p_camera`. The BEV cell holding `p_ego` depends only on the
//! calibration, so it is computed once per camera set ([`SplatIndex`]) and the splat becomes a
//! scatter-add.

use burn::config::Config;
use burn::tensor::{Device, Int, Tensor, TensorData};
use lidar2map::pose::Pose;
use lidar2map::{Error, GridSpec, Result};

/// One camera's calibration for the network's input image.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraGeometry {
    /// Row-major 3x3 pinhole intrinsics for the image as the network sees it (after any
    /// resize), pixels; pixel centres at integer coordinates.
    pub intrinsics: [[f64; 3]; 3],
    /// The camera → ego transform; camera frame x right, y down, z forward (optical axis).
    pub ego_from_camera: Pose,
}

impl CameraGeometry {
    /// Checks and wraps a calibration: the intrinsics must be finite, upper triangular with a
    /// last row `[0, 0, 1]` and positive focal lengths.
    pub fn new(intrinsics: [[f64; 3]; 3], ego_from_camera: Pose) -> Result<Self> {
        let k = &intrinsics;
        let finite = k.iter().flatten().all(|v| v.is_finite());
        if !finite || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] || !(k[0][0] > 0.0 && k[1][1] > 0.0) {
            return Err(Error::InvalidArgument(format!(
                "camera intrinsics: expected a finite upper-triangular pinhole matrix with fx, fy > 0 and last row [0, 0, 1], found {intrinsics:?}"
            )));
        }
        Ok(Self { intrinsics, ego_from_camera })
    }

    /// The calibration of the same camera after resizing its image by `scale_x` and `scale_y`
    /// (new size = old size x scale), keeping pixel centres at integer coordinates.
    pub fn resized(&self, scale_x: f64, scale_y: f64) -> Self {
        let mut k = self.intrinsics;
        k[0][0] *= scale_x;
        k[0][1] *= scale_x;
        k[0][2] = (k[0][2] + 0.5) * scale_x - 0.5;
        k[1][1] *= scale_y;
        k[1][2] = (k[1][2] + 0.5) * scale_y - 0.5;
        Self { intrinsics: k, ego_from_camera: self.ego_from_camera }
    }

    /// The ray `K⁻¹ [u, v, 1]ᵀ` through pixel `(u, v)` in the camera frame (unit depth).
    pub fn pixel_ray(&self, u: f64, v: f64) -> [f64; 3] {
        let k = &self.intrinsics;
        let y = (v - k[1][2]) / k[1][1];
        let x = (u - k[0][2] - k[0][1] * y) / k[0][0];
        [x, y, 1.0]
    }
}

/// The frustum of the camera branch: input image size, feature stride and depth bins.
#[derive(Config, Debug)]
pub struct FrustumConfig {
    /// Height of the network's input image, pixels.
    pub image_height: usize,
    /// Width of the network's input image, pixels.
    pub image_width: usize,
    /// Output stride of the image encoder (4, 8, 16 or 32).
    #[config(default = 8)]
    pub feature_stride: usize,
    /// Nearest depth, metres (inclusive).
    #[config(default = 1.0)]
    pub depth_min_m: f64,
    /// Farthest depth, metres (exclusive).
    #[config(default = 60.0)]
    pub depth_max_m: f64,
    /// Depth bin size, metres.
    #[config(default = 0.5)]
    pub depth_step_m: f64,
}

impl FrustumConfig {
    /// Number of depth bins `D = (max - min) / step` (118 for the defaults).
    pub fn depth_bins(&self) -> Result<usize> {
        let span = self.depth_max_m - self.depth_min_m;
        let bins = span / self.depth_step_m;
        if !(span > 0.0 && self.depth_step_m > 0.0 && bins.is_finite() && self.depth_min_m > 0.0)
            || (bins - bins.round()).abs() > 1e-6
        {
            return Err(Error::InvalidArgument(format!(
                "camera depth bins: [{}, {}) m must be non-empty, start > 0 and be a whole number of {} m bins",
                self.depth_min_m, self.depth_max_m, self.depth_step_m
            )));
        }
        Ok(bins.round() as usize)
    }

    /// The centre of depth bin `k`, metres.
    pub fn depth_m(&self, k: usize) -> f64 {
        self.depth_min_m + (k as f64 + 0.5) * self.depth_step_m
    }

    /// The feature-map size `[h, w]`: the image size halved (rounding up) once per factor 2 of
    /// the stride, as the encoder's stride-2 convolutions do.
    pub fn feature_size(&self) -> Result<[usize; 2]> {
        let s = self.feature_stride;
        if !s.is_power_of_two() || !(4..=32).contains(&s) {
            return Err(Error::InvalidArgument(format!(
                "camera feature stride: expected 4, 8, 16 or 32, found {s}"
            )));
        }
        if self.image_height == 0 || self.image_width == 0 {
            return Err(Error::InvalidArgument(format!(
                "camera image size: expected > 0, found {} x {}",
                self.image_height, self.image_width
            )));
        }
        let half = |n: usize| (0..s.trailing_zeros()).fold(n, |n, _| n.div_ceil(2));
        Ok([half(self.image_height), half(self.image_width)])
    }
}

/// The frustum-point → BEV-cell map of one camera set (geometry only).
///
/// Frustum points are numbered `((camera * D + k) * h + i) * w + j`, the layout of the lifted
/// features; `cell_of_point[p]` is the flat cell `row * cols + col` of [`GridSpec`] or
/// `rows * cols` (a discard cell) for points outside the grid.
#[derive(Clone, Debug)]
pub struct SplatIndex {
    /// Number of cameras.
    pub num_cameras: usize,
    /// Depth bins `D`.
    pub depth_bins: usize,
    /// Feature-map size `[h, w]`.
    pub feature_size: [usize; 2],
    /// BEV rows (y).
    pub rows: usize,
    /// BEV columns (x).
    pub cols: usize,
    /// Flat cell per frustum point (`rows * cols` = outside).
    pub cell_of_point: Vec<u32>,
    /// `cell_of_point` on the device, for the scatter-add.
    pub index: Tensor<1, Int>,
}

impl SplatIndex {
    /// Precomputes the index for `cameras` on `grid`.
    pub fn new(
        cameras: &[CameraGeometry],
        frustum: &FrustumConfig,
        grid: &GridSpec,
        device: &Device,
    ) -> Result<Self> {
        grid.validate()?;
        let depth_bins = frustum.depth_bins()?;
        let [h, w] = frustum.feature_size()?;
        let (rows, cols) = (grid.rows(), grid.cols());
        let discard = (rows * cols) as u32;
        let s = frustum.feature_stride as f64;
        let mut cell_of_point = Vec::with_capacity(cameras.len() * depth_bins * h * w);
        for camera in cameras {
            for k in 0..depth_bins {
                let depth = frustum.depth_m(k);
                for i in 0..h {
                    let v = i as f64 * s + (s - 1.0) / 2.0;
                    for j in 0..w {
                        let u = j as f64 * s + (s - 1.0) / 2.0;
                        let ray = camera.pixel_ray(u, v);
                        let p =
                            camera.ego_from_camera.transform_point([ray[0] * depth, ray[1] * depth, depth]);
                        let cell = grid
                            .cell_of(p[0] as f32, p[1] as f32, p[2] as f32)
                            .map_or(discard, |(r, c)| (r * cols + c) as u32);
                        cell_of_point.push(cell);
                    }
                }
            }
        }
        let as_i64: Vec<i64> = cell_of_point.iter().map(|&c| c as i64).collect();
        let n = as_i64.len();
        let index = Tensor::from_data(TensorData::new(as_i64, [n]), device);
        Ok(Self {
            num_cameras: cameras.len(),
            depth_bins,
            feature_size: [h, w],
            rows,
            cols,
            cell_of_point,
            index,
        })
    }

    /// Number of frustum points.
    pub fn num_points(&self) -> usize {
        self.cell_of_point.len()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A camera at `height_m` above the ego origin looking along +x (forward), with a principal
    /// point at the image centre.
    pub(crate) fn forward_camera(image: [usize; 2], focal_px: f64, height_m: f64) -> CameraGeometry {
        forward_camera_at(image, focal_px, [0.0, 0.0, height_m])
    }

    /// A forward-looking camera (as [`forward_camera`]) mounted at `position_m` in the ego frame.
    pub(crate) fn forward_camera_at(
        image: [usize; 2],
        focal_px: f64,
        position_m: [f64; 3],
    ) -> CameraGeometry {
        let [h, w] = image;
        let [tx, ty, tz] = position_m;
        let k = [
            [focal_px, 0.0, (w as f64 - 1.0) / 2.0],
            [0.0, focal_px, (h as f64 - 1.0) / 2.0],
            [0.0, 0.0, 1.0],
        ];
        // ego x = camera z, ego y = -camera x, ego z = -camera y.
        let m = [[0.0, 0.0, 1.0, tx], [-1.0, 0.0, 0.0, ty], [0.0, -1.0, 0.0, tz], [0.0, 0.0, 0.0, 1.0]];
        CameraGeometry::new(k, Pose::from_matrix_row_major(&m).unwrap()).unwrap()
    }

    #[test]
    fn central_ray_of_a_forward_camera_runs_along_x() {
        let grid = GridSpec::MAP_SETTING;
        // 8 x 8 feature map at stride 8: the principal point (31.5, 31.5) is the centre pixel of
        // no feature cell, so use a 72 x 72 image (9 x 9 cells, centre cell (4, 4) at 35.5).
        let frustum = FrustumConfig::new(72, 72);
        let camera = forward_camera([72, 72], 40.0, 1.5);
        let index = SplatIndex::new(std::slice::from_ref(&camera), &frustum, &grid, &Device::flex()).unwrap();
        assert_eq!(index.feature_size, [9, 9]);
        assert_eq!(index.depth_bins, 118);
        let [h, w] = index.feature_size;
        let cols = grid.cols();
        for k in 0..index.depth_bins {
            let depth = frustum.depth_m(k);
            let cell = index.cell_of_point[(k * h + 4) * w + 4] as usize;
            if depth < 30.0 {
                // Bin centres can sit exactly on a cell border: allow the neighbouring cell.
                let (x, y) = grid.cell_centre_m(cell / cols, cell % cols);
                assert!((x as f64 - depth).abs() <= 0.15 + 1e-4, "bin {k}: x {x} vs {depth} m");
                assert!((y as f64).abs() <= 0.15 + 1e-4, "bin {k}: y {y}");
            } else {
                assert_eq!(cell, grid.cells(), "bin {k} at {depth} m is beyond the grid");
            }
        }
        // Points at up to 30 m land on the grid, farther ones are discarded.
        let on_grid =
            (0..index.depth_bins).filter(|&k| index.cell_of_point[(k * h + 4) * w + 4] < grid.cells() as u32);
        assert_eq!(on_grid.count(), 58); // centres 1.25 .. 29.75 m
    }

    #[test]
    fn a_ray_to_the_left_lands_left() {
        let grid = GridSpec::MAP_SETTING;
        let frustum = FrustumConfig::new(72, 72);
        let camera = forward_camera([72, 72], 40.0, 1.5);
        let index = SplatIndex::new(&[camera], &frustum, &grid, &Device::flex()).unwrap();
        let [h, w] = index.feature_size;
        // Column 0 (left of the image; pixel u = 3.5, 32 px left of the principal point) at depth
        // bin 20 (11.25 m): y = +11.25 * 32 / 40 m.
        let k = 20;
        let cell = index.cell_of_point[(k * h + 4) * w] as usize;
        let (x, y) = grid.cell_centre_m(cell / grid.cols(), cell % grid.cols());
        let (d, y_want) = (frustum.depth_m(k), frustum.depth_m(k) * 32.0 / 40.0);
        assert!(
            (x as f64 - d).abs() <= 0.15 && (y as f64 - y_want).abs() <= 0.15,
            "({x}, {y}) vs ({d}, {y_want})"
        );
    }

    #[test]
    fn bad_geometry_is_rejected() {
        let pose = Pose::identity();
        assert!(CameraGeometry::new([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]], pose).is_err());
        assert!(CameraGeometry::new([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0]], pose).is_err());
        assert!(FrustumConfig::new(64, 64).with_depth_step_m(0.7).depth_bins().is_err());
        assert!(FrustumConfig::new(64, 64).with_feature_stride(6).feature_size().is_err());
    }

    #[test]
    fn resizing_keeps_pixel_centres() {
        let camera = forward_camera([900, 1600], 1200.0, 1.5);
        let small = camera.resized(0.44, 256.0 / 900.0);
        // The ray through a pixel centre of the original image equals the ray through the same
        // point of the resized image.
        let (u, v) = (100.0, 700.0);
        let a = camera.pixel_ray(u, v);
        let b = small.pixel_ray((u + 0.5) * 0.44 - 0.5, (v + 0.5) * 256.0 / 900.0 - 0.5);
        assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12);
    }
}
