//! The camera branch in the Lift-Splat-Shoot manner.
//!
//! Images → [`ImageEncoder`] → a 1x1 "depthnet" to `D + C` channels → softmax over the `D`
//! depth bins → outer product of the depth distribution with the `C` context channels (lift:
//! one `C`-vector per frustum point, weighted by its depth probability) → every frustum point
//! summed into the BEV cell that holds it (splat, a scatter-add through the precomputed
//! [`SplatIndex`]).

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, IndexingUpdateOp, Tensor};
use lidar2map::{Error, Result};

use super::frustum::{FrustumConfig, SplatIndex};
use super::image_encoder::{ImageEncoder, ImageEncoderConfig};

/// Configuration of [`CameraLss`].
#[derive(Config, Debug)]
pub struct CameraLssConfig {
    /// Image size, feature stride and depth bins.
    pub frustum: FrustumConfig,
    /// The image encoder (its stride must equal the frustum's feature stride).
    #[config(default = "ImageEncoderConfig::new()")]
    pub encoder: ImageEncoderConfig,
    /// BEV feature channels `C` (the context channels of the depthnet).
    #[config(default = 128)]
    pub bev_channels: usize,
}

impl CameraLssConfig {
    /// Builds the camera branch.
    pub fn init(&self, device: &Device) -> Result<CameraLss> {
        if self.encoder.stride != self.frustum.feature_stride {
            return Err(Error::InvalidArgument(format!(
                "camera branch: image encoder stride {} differs from the frustum's feature stride {}",
                self.encoder.stride, self.frustum.feature_stride
            )));
        }
        if self.bev_channels == 0 {
            return Err(Error::InvalidArgument("camera branch: bev_channels must be > 0".into()));
        }
        let depth_bins = self.frustum.depth_bins()?;
        let encoder = self.encoder.init(device)?;
        let depthnet =
            Conv2dConfig::new([self.encoder.out_channels()?, depth_bins + self.bev_channels], [1, 1])
                .init(device);
        Ok(CameraLss {
            encoder,
            depthnet,
            depth_bins,
            bev_channels: self.bev_channels,
            feature_size: self.frustum.feature_size()?,
        })
    }
}

/// The camera branch: images of a camera set in, a camera BEV feature map out.
#[derive(Module, Debug)]
pub struct CameraLss {
    encoder: ImageEncoder,
    depthnet: Conv2d,
    depth_bins: usize,
    bev_channels: usize,
    feature_size: [usize; 2],
}

impl CameraLss {
    /// BEV channels `C`.
    pub fn bev_channels(&self) -> usize {
        self.bev_channels
    }

    /// Depth bins `D`.
    pub fn depth_bins(&self) -> usize {
        self.depth_bins
    }

    /// The depth distribution and context features of every camera, lifted to frustum points.
    ///
    /// # Shapes
    /// - `images`: `[B, N_cam, 3, H_img, W_img]`
    /// - output: `[B, C, N_cam * D * h * w]`, point `((camera * D + k) * h + i) * w + j`
    pub fn lift(&self, images: Tensor<5>) -> Result<Tensor<3>> {
        let [b, n, c, hi, wi] = images.dims();
        let features = self.encoder.forward(images.reshape([b * n, c, hi, wi]));
        let [_, _, h, w] = features.dims();
        if [h, w] != self.feature_size {
            return Err(Error::InvalidArgument(format!(
                "camera branch: images of {hi} x {wi} give {h} x {w} features, the frustum expects {:?}",
                self.feature_size
            )));
        }
        let (d, cc) = (self.depth_bins, self.bev_channels);
        let out = crate::model::precision::conv2d(&self.depthnet, features);
        let depth = softmax(out.clone().narrow(1, 0, d), 1); // [BN, D, h, w]
        let context = out.narrow(1, d, cc); // [BN, C, h, w]
        let lifted: Tensor<5> = depth.unsqueeze_dim::<5>(1) * context.unsqueeze_dim::<5>(2); // [BN, C, D, h, w]
        Ok(lifted.reshape([b, n, cc, d * h * w]).swap_dims(1, 2).reshape([b, cc, n * d * h * w]))
    }

    /// Lift and splat: the camera BEV feature.
    ///
    /// `geometry` holds one [`SplatIndex`] shared by the batch, or one per batch item.
    ///
    /// # Shapes
    /// - `images`: `[B, N_cam, 3, H_img, W_img]`
    /// - output: `[B, C, rows, cols]`
    pub fn forward(&self, images: Tensor<5>, geometry: &[SplatIndex]) -> Result<Tensor<4>> {
        let [b, n, ..] = images.dims();
        if let Some(g) = geometry.iter().find(|g| g.num_cameras != n) {
            return Err(Error::InvalidArgument(format!(
                "camera branch: {n} images per sample but the camera geometry has {} cameras",
                g.num_cameras
            )));
        }
        let lifted = self.lift(images)?;
        match geometry {
            [shared] => splat(lifted, shared),
            per_item if per_item.len() == b => {
                let parts = per_item
                    .iter()
                    .enumerate()
                    .map(|(i, g)| splat(lifted.clone().narrow(0, i, 1), g))
                    .collect::<Result<Vec<_>>>()?;
                Ok(Tensor::cat(parts, 0))
            }
            other => Err(Error::InvalidArgument(format!(
                "camera branch: expected 1 or {b} camera geometries, found {}",
                other.len()
            ))),
        }
    }
}

/// Sums every frustum point's features into its BEV cell (points outside the grid dropped).
///
/// # Shapes
/// - `values`: `[B, C, P]` with `P = index.num_points()`
/// - output: `[B, C, rows, cols]`
pub fn splat(values: Tensor<3>, index: &SplatIndex) -> Result<Tensor<4>> {
    let [b, c, p] = values.dims();
    if p != index.num_points() {
        return Err(Error::InvalidArgument(format!(
            "splat: {p} frustum points, the camera geometry has {}",
            index.num_points()
        )));
    }
    let cells = index.rows * index.cols;
    let device = values.device();
    let target = Tensor::<3>::zeros([b, c, cells + 1], &device);
    let summed =
        target.select_assign(2, index.index.clone().to_device(&device), values, IndexingUpdateOp::Add);
    Ok(summed.narrow(2, 0, cells).reshape([b, c, index.rows, index.cols]))
}

#[cfg(test)]
mod tests {
    use burn::tensor::TensorData;
    use lidar2map::GridSpec;

    use super::*;
    use crate::teacher::frustum::tests::{forward_camera, forward_camera_at};

    /// A small grid (20 m x 10 m at 0.5 m) so the tests run fast.
    fn small_grid() -> GridSpec {
        GridSpec {
            x_min_m: -10.0,
            x_max_m: 10.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            z_min_m: -5.0,
            z_max_m: 5.0,
            resolution_m: 0.5,
        }
    }

    fn small_frustum() -> FrustumConfig {
        FrustumConfig::new(72, 72).with_depth_min_m(1.0).with_depth_max_m(15.0).with_depth_step_m(1.0)
    }

    #[test]
    fn splat_puts_a_rays_features_into_the_cells_along_it() {
        let device = Device::flex();
        let grid = small_grid();
        let frustum = small_frustum();
        // Mounted 0.2 m forward and 0.1 m left so no point sits on a cell border.
        let camera = forward_camera_at([72, 72], 40.0, [0.2, 0.1, 1.0]);
        let index = SplatIndex::new(&[camera], &frustum, &grid, &device).unwrap();
        let [h, w] = index.feature_size;
        let d = index.depth_bins;
        // Channel 0: 1 on the central ray's points only; channel 1: 1 everywhere.
        let p = index.num_points();
        let mut v = vec![0f32; 2 * p];
        for k in 0..d {
            v[(k * h + 4) * w + 4] = 1.0;
        }
        v[p..].iter_mut().for_each(|x| *x = 1.0);
        let bev = splat(Tensor::from_data(TensorData::new(v, [1, 2, p]), &device), &index).unwrap();
        assert_eq!(bev.dims(), [1, 2, grid.rows(), grid.cols()]);
        let bev = bev.into_data().try_into_vec_as::<f32>().unwrap();
        let cells = grid.cells();
        let ray = &bev[..cells];
        // The central ray runs along y = 0.1 m (the row centred at 0.25 m); its bins at depths
        // 1.5 .. 9.5 m reach x = 1.7 .. 9.7 m, one each in the cells centred at 1.75 .. 9.75 m.
        for (cell, &value) in ray.iter().enumerate() {
            let (x, y) = grid.cell_centre_m(cell / grid.cols(), cell % grid.cols());
            let expected =
                if (y - 0.25).abs() < 1e-3 && (1.0..10.0).contains(&x) && ((x - 0.75) % 1.0).abs() < 1e-3 {
                    1.0
                } else {
                    0.0
                };
            assert_eq!(value, expected, "cell ({x}, {y})");
        }
        assert_eq!(ray.iter().sum::<f32>(), 9.0);
        // Channel 1 counts the frustum points per cell: all on-grid points are accounted for.
        let on_grid = index.cell_of_point.iter().filter(|&&c| (c as usize) < cells).count();
        assert_eq!(bev[cells..].iter().sum::<f32>(), on_grid as f32);
        // Nothing lands behind the camera.
        for (cell, &count) in bev[cells..].iter().enumerate() {
            if count > 0.0 {
                assert!(grid.cell_centre_m(cell / grid.cols(), cell % grid.cols()).0 > 0.2);
            }
        }
    }

    #[test]
    fn lift_and_splat_shapes() {
        let device = Device::flex();
        let grid = small_grid();
        let config = CameraLssConfig::new(small_frustum())
            .with_encoder(ImageEncoderConfig::new().with_width(8).with_blocks_per_stage(1))
            .with_bev_channels(6);
        let branch = config.init(&device).unwrap();
        let cameras = [forward_camera([72, 72], 40.0, 1.0), forward_camera([72, 72], 30.0, 1.2)];
        let index = SplatIndex::new(&cameras, &config.frustum, &grid, &device).unwrap();
        let images = Tensor::<5>::random([2, 2, 3, 72, 72], burn::tensor::Distribution::Default, &device);
        let lifted = branch.lift(images.clone()).unwrap();
        assert_eq!(lifted.dims(), [2, 6, 2 * 14 * 9 * 9]);
        let bev = branch.forward(images.clone(), std::slice::from_ref(&index)).unwrap();
        assert_eq!(bev.dims(), [2, 6, 20, 40]);
        // Per-item geometry gives the same result when the items share a calibration.
        let per_item = branch.forward(images.clone(), &[index.clone(), index.clone()]).unwrap();
        let (a, b) = (
            bev.into_data().try_into_vec_as::<f32>().unwrap(),
            per_item.into_data().try_into_vec_as::<f32>().unwrap(),
        );
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5));
        // Wrong camera count or image size is a clear error.
        let one_camera = Tensor::<5>::zeros([2, 1, 3, 72, 72], &device);
        assert!(branch.forward(one_camera, std::slice::from_ref(&index)).is_err());
        let wrong_size = Tensor::<5>::zeros([2, 2, 3, 64, 64], &device);
        assert!(branch.forward(wrong_size, std::slice::from_ref(&index)).is_err());
        assert!(CameraLssConfig::new(small_frustum().with_feature_stride(16)).init(&device).is_err());
    }
}
