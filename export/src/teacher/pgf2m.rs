//! PGF²M, the position-guided feature fusion of camera and LiDAR BEV features.
//!
//! ```text
//! s1 = BN(LeakyReLU(Conv3x3([camera, lidar])))            -> C channels
//! s2 = BN(LeakyReLU(Conv3x3([s1, x_pos, y_pos])))         (positions in [-1, 1])
//! s3 = sigmoid(MLP(AvgPool(s2))) ⊙ s2                      (channel attention)
//! out = s3 + camera
//! ```

use crate::model::precision::conv2d;
use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, LeakyRelu, LeakyReluConfig, Linear, LinearConfig, PaddingConfig2d, Relu,
};
use burn::tensor::activation::sigmoid;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Tensor, TensorData};
use lidar2map::{Error, Result};

/// Configuration of [`Pgf2m`].
#[derive(Config, Debug)]
pub struct Pgf2mConfig {
    /// Channels of the camera BEV feature; also the output channels (the residual adds it).
    #[config(default = 128)]
    pub camera_channels: usize,
    /// Channels of the LiDAR BEV feature.
    #[config(default = 128)]
    pub lidar_channels: usize,
    /// Hidden width of the attention MLP is `camera_channels / attention_reduction` (at least 1).
    #[config(default = 16)]
    pub attention_reduction: usize,
    /// Negative slope of the LeakyReLUs.
    #[config(default = 0.01)]
    pub negative_slope: f64,
}

impl Pgf2mConfig {
    /// Builds the fusion module.
    pub fn init(&self, device: &Device) -> Result<Pgf2m> {
        let c = self.camera_channels;
        if c == 0 || self.lidar_channels == 0 || self.attention_reduction == 0 {
            return Err(Error::InvalidArgument(format!(
                "PGF²M: channels and reduction must be > 0, found {self:?}"
            )));
        }
        let conv3 = |c_in: usize| {
            Conv2dConfig::new([c_in, c], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let hidden = (c / self.attention_reduction).max(1);
        Ok(Pgf2m {
            fuse: conv3(c + self.lidar_channels),
            fuse_bn: BatchNormConfig::new(c).init(device),
            position: conv3(c + 2),
            position_bn: BatchNormConfig::new(c).init(device),
            attention_fc1: LinearConfig::new(c, hidden).init(device),
            attention_fc2: LinearConfig::new(hidden, c).init(device),
            leaky: LeakyReluConfig::new().with_negative_slope(self.negative_slope).init(),
            relu: Relu::new(),
            camera_channels: c,
            lidar_channels: self.lidar_channels,
        })
    }
}

/// Position-guided fusion of camera and LiDAR BEV features.
#[derive(Module, Debug)]
pub struct Pgf2m {
    fuse: Conv2d,
    fuse_bn: BatchNorm,
    position: Conv2d,
    position_bn: BatchNorm,
    attention_fc1: Linear,
    attention_fc2: Linear,
    leaky: LeakyRelu,
    relu: Relu,
    camera_channels: usize,
    lidar_channels: usize,
}

/// The two relative-position channels: x (along columns) and y (along rows), each running
/// linearly over [-1, 1] across the map (0 for a single cell).
///
/// # Shapes
/// - output: `[B, 2, H, W]`
pub fn position_channels(batch: usize, rows: usize, cols: usize, device: &Device) -> Tensor<4> {
    let ramp = |i: usize, n: usize| if n > 1 { -1.0 + 2.0 * i as f32 / (n - 1) as f32 } else { 0.0 };
    let mut v = Vec::with_capacity(2 * rows * cols);
    v.extend((0..rows * cols).map(|cell| ramp(cell % cols, cols)));
    v.extend((0..rows * cols).map(|cell| ramp(cell / cols, rows)));
    Tensor::<4>::from_data(TensorData::new(v, [1, 2, rows, cols]), device).repeat_dim(0, batch)
}

impl Pgf2m {
    /// Fuses the camera and LiDAR BEV features.
    ///
    /// # Shapes
    /// - `camera_bev`: `[B, C_cam, H, W]`
    /// - `lidar_bev`: `[B, C_lidar, H, W]`
    /// - output: `[B, C_cam, H, W]`
    pub fn forward(&self, camera_bev: Tensor<4>, lidar_bev: Tensor<4>) -> Result<Tensor<4>> {
        let [b, cc, h, w] = camera_bev.dims();
        let [lb, lc, lh, lw] = lidar_bev.dims();
        if cc != self.camera_channels || lc != self.lidar_channels || [b, h, w] != [lb, lh, lw] {
            return Err(Error::InvalidArgument(format!(
                "PGF²M: camera BEV [{b}, {cc}, {h}, {w}] and LiDAR BEV [{lb}, {lc}, {lh}, {lw}] do not match the \
                 configured {} camera / {} LiDAR channels on one grid",
                self.camera_channels, self.lidar_channels
            )));
        }
        let s1 = self.fuse_bn.forward(
            self.leaky.forward(conv2d(&self.fuse, Tensor::cat(vec![camera_bev.clone(), lidar_bev], 1))),
        );
        let pos = position_channels(b, h, w, &s1.device());
        let s2 = self
            .position_bn
            .forward(self.leaky.forward(conv2d(&self.position, Tensor::cat(vec![s1, pos], 1))));
        let pooled: Tensor<2> = adaptive_avg_pool2d(s2.clone(), [1, 1]).reshape([b, cc]);
        let attention =
            sigmoid(self.attention_fc2.forward(self.relu.forward(self.attention_fc1.forward(pooled))));
        let s3 = s2 * attention.reshape([b, cc, 1, 1]);
        Ok(s3 + camera_bev)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_channels_span_minus_one_to_one() {
        let p = position_channels(2, 3, 5, &Device::flex());
        assert_eq!(p.dims(), [2, 2, 3, 5]);
        let v = p.into_data().try_into_vec_as::<f32>().unwrap();
        assert_eq!(&v[0..5], &[-1.0, -0.5, 0.0, 0.5, 1.0]);
        assert_eq!(v[15], -1.0);
        assert_eq!(v[15 + 5], 0.0);
        assert_eq!(v[15 + 14], 1.0);
        assert_eq!(&v[30..60], &v[0..30]);
    }

    #[test]
    fn fusion_shapes_and_checks() {
        let device = Device::flex();
        let fusion =
            Pgf2mConfig::new().with_camera_channels(16).with_lidar_channels(8).init(&device).unwrap();
        let cam = Tensor::<4>::random([2, 16, 6, 10], burn::tensor::Distribution::Default, &device);
        let lidar = Tensor::<4>::random([2, 8, 6, 10], burn::tensor::Distribution::Default, &device);
        assert_eq!(fusion.forward(cam.clone(), lidar.clone()).unwrap().dims(), [2, 16, 6, 10]);
        assert!(fusion.forward(cam.clone(), cam).is_err());
        assert!(fusion.forward(Tensor::zeros([2, 16, 6, 9], &device), lidar).is_err());
    }

    #[test]
    fn the_position_channels_make_the_output_position_dependent() {
        // Constant inputs: without the position channels every interior cell would compute
        // exactly the same sums (bit-identical values). A zero camera feature leaves the
        // residual out, so no difference is rounded away against it; all channels count, as
        // the weights are random (one channel compared with a fixed tolerance, after a
        // residual of 1, failed now and then).
        let device = Device::flex();
        let fusion = Pgf2mConfig::new().with_camera_channels(4).with_lidar_channels(4).init(&device).unwrap();
        let out = fusion
            .forward(Tensor::zeros([1, 4, 8, 8], &device), Tensor::ones([1, 4, 8, 8], &device))
            .unwrap();
        let v = out.into_data().try_into_vec_as::<f32>().unwrap();
        let largest_difference =
            (0..4).map(|c| (v[c * 64 + 2 * 8 + 2] - v[c * 64 + 5 * 8 + 5]).abs()).fold(0.0f32, f32::max);
        assert!(largest_difference > 1e-6, "interior cells (2, 2) and (5, 5) equal in every channel: {v:?}");
    }
}
