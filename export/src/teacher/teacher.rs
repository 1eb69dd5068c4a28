//! The camera + LiDAR teacher: camera branch, PGF²M fusion, its own BEV decoder and head.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use lidar2map::{Error, Result};

use super::camera_lss::{CameraLss, CameraLssConfig};
use super::decoder::{BevDecoder, DecoderOutput};
use super::frustum::SplatIndex;
use super::pgf2m::{Pgf2m, Pgf2mConfig};

/// Configuration of [`Teacher`].
#[derive(Config, Debug)]
pub struct TeacherConfig {
    /// Channels of the LiDAR BEV feature (the student's pillar-encoder output, C = 128).
    #[config(default = 128)]
    pub lidar_channels: usize,
    /// Number of cameras (0, 1, 2 or 6 in the paper). 0 removes the camera branch and the
    /// fusion: the teacher is then its decoder on the LiDAR BEV feature.
    #[config(default = 1)]
    pub num_cameras: usize,
    /// The camera branch (used when `num_cameras > 0`).
    pub camera: CameraLssConfig,
    /// Attention MLP reduction of the fusion.
    #[config(default = 16)]
    pub attention_reduction: usize,
}

impl TeacherConfig {
    /// Builds the teacher around `decoder` (its own BEV-FPD and head, taking
    /// `camera.bev_channels` input channels, or `lidar_channels` with no camera).
    pub fn init<D: BevDecoder>(&self, decoder: D, device: &Device) -> Result<Teacher<D>> {
        let (camera, fusion) = if self.num_cameras == 0 {
            (None, None)
        } else {
            let camera = self.camera.init(device)?;
            let fusion = Pgf2mConfig::new()
                .with_camera_channels(self.camera.bev_channels)
                .with_lidar_channels(self.lidar_channels)
                .with_attention_reduction(self.attention_reduction)
                .init(device)?;
            (Some(camera), Some(fusion))
        };
        Ok(Teacher {
            camera,
            fusion,
            decoder,
            num_cameras: self.num_cameras,
            lidar_channels: self.lidar_channels,
        })
    }
}

/// What the teacher produces in one forward pass.
#[derive(Clone, Debug)]
pub struct TeacherOutput {
    /// The camera BEV feature `[B, C, H, W]` (none without cameras).
    pub camera_bev: Option<Tensor<4>>,
    /// The decoder's input: the fused feature, or the LiDAR feature without cameras.
    pub fused_bev: Tensor<4>,
    /// The decoder's levels and logits.
    pub decoded: DecoderOutput,
}

/// The camera + LiDAR teacher.
#[derive(Module, Debug)]
pub struct Teacher<D> {
    camera: Option<CameraLss>,
    fusion: Option<Pgf2m>,
    decoder: D,
    num_cameras: usize,
    lidar_channels: usize,
}

impl<D: BevDecoder> Teacher<D> {
    /// Number of cameras the teacher expects.
    pub fn num_cameras(&self) -> usize {
        self.num_cameras
    }

    /// The teacher's decoder.
    pub fn decoder(&self) -> &D {
        &self.decoder
    }

    /// Runs the teacher.
    ///
    /// `images` and `geometry` (one [`SplatIndex`] for the batch, or one per item) are needed
    /// when the teacher has cameras and ignored otherwise.
    ///
    /// # Shapes
    /// - `lidar_bev`: `[B, C_lidar, H, W]` (the student's pillar-encoder output)
    /// - `images`: `[B, N_cam, 3, H_img, W_img]`
    /// - output: see [`TeacherOutput`]; logits `[B, K, H, W]`
    pub fn forward(
        &self,
        lidar_bev: Tensor<4>,
        images: Option<Tensor<5>>,
        geometry: &[SplatIndex],
    ) -> Result<TeacherOutput> {
        let [b, c, h, w] = lidar_bev.dims();
        if c != self.lidar_channels {
            return Err(Error::InvalidArgument(format!(
                "teacher: LiDAR BEV feature has {c} channels, expected {}",
                self.lidar_channels
            )));
        }
        let (camera_bev, fused_bev) = match (&self.camera, &self.fusion) {
            (Some(camera), Some(fusion)) => {
                let images = images.ok_or_else(|| {
                    Error::InvalidArgument(format!(
                        "teacher: configured for {} cameras but got no images",
                        self.num_cameras
                    ))
                })?;
                let camera_bev = camera.forward(images, geometry)?;
                let [cb, _, ch, cw] = camera_bev.dims();
                if [cb, ch, cw] != [b, h, w] {
                    return Err(Error::InvalidArgument(format!(
                        "teacher: camera BEV grid [{cb}, {ch}, {cw}] differs from the LiDAR BEV grid [{b}, {h}, {w}]"
                    )));
                }
                let fused = fusion.forward(camera_bev.clone(), lidar_bev)?;
                (Some(camera_bev), fused)
            }
            _ => (None, lidar_bev),
        };
        let decoded = self.decoder.decode(fused_bev.clone());
        Ok(TeacherOutput { camera_bev, fused_bev, decoded })
    }
}

#[cfg(test)]
mod tests {
    use burn::nn::conv::{Conv2d, Conv2dConfig};
    use burn::nn::PaddingConfig2d;
    use burn::tensor::Distribution;
    use lidar2map::GridSpec;

    use super::*;
    use crate::teacher::frustum::tests::forward_camera;
    use crate::teacher::frustum::FrustumConfig;
    use crate::teacher::image_encoder::ImageEncoderConfig;

    /// A one-convolution stand-in decoder for the tests (the real one is the student's BEV-FPD):
    /// one level (its input) and a 3x3 convolution to the logits.
    #[derive(Module, Debug)]
    struct OneConvDecoder {
        head: Conv2d,
    }

    impl OneConvDecoder {
        fn new(c_in: usize, classes: usize, device: &Device) -> Self {
            let head = Conv2dConfig::new([c_in, classes], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device);
            Self { head }
        }
    }

    impl BevDecoder for OneConvDecoder {
        fn decode(&self, bev: Tensor<4>) -> DecoderOutput {
            DecoderOutput { levels: vec![bev.clone()], logits: self.head.forward(bev) }
        }
    }

    fn grid() -> GridSpec {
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

    fn config(num_cameras: usize) -> TeacherConfig {
        let frustum = FrustumConfig::new(72, 72).with_depth_max_m(15.0).with_depth_step_m(1.0);
        let camera = CameraLssConfig::new(frustum)
            .with_encoder(ImageEncoderConfig::new().with_width(8).with_blocks_per_stage(1))
            .with_bev_channels(8);
        TeacherConfig::new(camera)
            .with_lidar_channels(6)
            .with_num_cameras(num_cameras)
            .with_attention_reduction(4)
    }

    #[test]
    fn teacher_with_cameras_fuses_and_decodes() {
        let device = Device::flex();
        for cameras in [1usize, 2] {
            let cfg = config(cameras);
            let teacher = cfg.init(OneConvDecoder::new(8, 4, &device), &device).unwrap();
            let geometry: Vec<_> =
                (0..cameras).map(|i| forward_camera([72, 72], 40.0, 1.0 + 0.1 * i as f64)).collect();
            let index = SplatIndex::new(&geometry, &cfg.camera.frustum, &grid(), &device).unwrap();
            let lidar = Tensor::<4>::random([2, 6, 20, 40], Distribution::Default, &device);
            let images = Tensor::<5>::random([2, cameras, 3, 72, 72], Distribution::Default, &device);
            let out = teacher.forward(lidar.clone(), Some(images), std::slice::from_ref(&index)).unwrap();
            assert_eq!(out.camera_bev.as_ref().unwrap().dims(), [2, 8, 20, 40]);
            assert_eq!(out.fused_bev.dims(), [2, 8, 20, 40]);
            assert_eq!(out.decoded.logits.dims(), [2, 4, 20, 40]);
            assert!(teacher.forward(lidar, None, &[index]).is_err(), "missing images must be an error");
        }
    }

    #[test]
    fn zero_cameras_reduce_the_teacher_to_a_lidar_only_model() {
        let device = Device::flex();
        let decoder = OneConvDecoder::new(6, 4, &device);
        let decoder_params = decoder.num_params();
        let teacher = config(0).init(decoder, &device).unwrap();
        assert_eq!(teacher.num_params(), decoder_params, "no camera or fusion parameters");
        let lidar = Tensor::<4>::random([2, 6, 20, 40], Distribution::Default, &device);
        let out = teacher.forward(lidar.clone(), None, &[]).unwrap();
        assert!(out.camera_bev.is_none());
        let direct = teacher.decoder().decode(lidar).logits.into_data().try_into_vec_as::<f32>().unwrap();
        let got = out.decoded.logits.into_data().try_into_vec_as::<f32>().unwrap();
        assert_eq!(got, direct);
    }

    #[test]
    fn gradients_reach_the_camera_branch() {
        let device = Device::flex().autodiff();
        let cfg = config(1);
        let teacher = cfg.init(OneConvDecoder::new(8, 4, &device), &device).unwrap();
        let index =
            SplatIndex::new(&[forward_camera([72, 72], 40.0, 1.0)], &cfg.camera.frustum, &grid(), &device)
                .unwrap();
        let lidar = Tensor::<4>::random([1, 6, 20, 40], Distribution::Default, &device);
        let images = Tensor::<5>::random([1, 1, 3, 72, 72], Distribution::Default, &device).require_grad();
        let out = teacher.forward(lidar, Some(images.clone()), &[index]).unwrap();
        let grads = out.decoded.logits.sum().backward();
        let g = images.grad(&grads).unwrap().abs().sum().into_scalar::<f32>();
        assert!(g > 0.0, "no gradient reached the images through lift and splat");
    }
}
