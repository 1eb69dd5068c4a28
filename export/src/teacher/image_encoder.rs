//! A small ResNet-style image encoder for the camera branch, trained from scratch.
//!
//! A 3x3 stride-2 stem (`width` channels), then stages of residual basic blocks; each stage
//! after the first halves the resolution and doubles the channels, until the output stride is
//! `stride`. Stride 8: stem, stage 1 (`w`, /2), stage 2 (`2w`, /4), stage 3 (`4w`, /8).

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d, Relu};
use burn::tensor::{Device, Tensor};
use lidar2map::{Error, Result};

/// Configuration of [`ImageEncoder`].
#[derive(Config, Debug)]
pub struct ImageEncoderConfig {
    /// Input channels (3 for RGB).
    #[config(default = 3)]
    pub in_channels: usize,
    /// Channels of the stem and of the first stage.
    #[config(default = 32)]
    pub width: usize,
    /// Output stride: 4, 8, 16 or 32.
    #[config(default = 8)]
    pub stride: usize,
    /// Residual blocks per stage.
    #[config(default = 2)]
    pub blocks_per_stage: usize,
}

impl ImageEncoderConfig {
    /// Number of stages: one at the stem's resolution plus one per further halving.
    fn stages(&self) -> Result<usize> {
        match self.stride {
            4 => Ok(2),
            8 => Ok(3),
            16 => Ok(4),
            32 => Ok(5),
            s => Err(Error::InvalidArgument(format!(
                "image encoder stride: expected 4, 8, 16 or 32, found {s}"
            ))),
        }
    }

    /// Channels of the encoder's output.
    pub fn out_channels(&self) -> Result<usize> {
        Ok(self.width << (self.stages()? - 1))
    }

    /// The output size for an input of `[height, width]` pixels (each stride-2 3x3 convolution
    /// with padding 1 maps `n` to `ceil(n / 2)`).
    pub fn output_size(&self, input: [usize; 2]) -> Result<[usize; 2]> {
        let halvings = self.stages()?;
        let half = |n: usize| (0..halvings).fold(n, |n, _| n.div_ceil(2));
        Ok([half(input[0]), half(input[1])])
    }

    /// Builds the encoder.
    pub fn init(&self, device: &Device) -> Result<ImageEncoder> {
        let stages = self.stages()?;
        if self.width == 0 || self.in_channels == 0 || self.blocks_per_stage == 0 {
            return Err(Error::InvalidArgument(format!(
                "image encoder: width, in_channels and blocks_per_stage must be > 0, found {self:?}"
            )));
        }
        let stem = ConvBn::new(self.in_channels, self.width, 2, device);
        let mut blocks = Vec::new();
        let mut channels = self.width;
        for stage in 0..stages {
            let out = self.width << stage;
            for i in 0..self.blocks_per_stage {
                let stride = if stage > 0 && i == 0 { 2 } else { 1 };
                blocks.push(BasicBlock::new(channels, out, stride, device));
                channels = out;
            }
        }
        Ok(ImageEncoder { stem, blocks, relu: Relu::new() })
    }
}

/// A 3x3 convolution (no bias) followed by batch normalisation.
#[derive(Module, Debug)]
struct ConvBn {
    conv: Conv2d,
    bn: BatchNorm,
}

impl ConvBn {
    fn new(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Self {
        let conv = Conv2dConfig::new([c_in, c_out], [3, 3])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(device);
        Self { conv, bn: BatchNormConfig::new(c_out).init(device) }
    }

    /// # Shapes
    /// - `x`: `[N, C_in, H, W]` → `[N, C_out, H / s, W / s]`
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(crate::model::precision::conv2d(&self.conv, x))
    }
}

/// A residual basic block: two 3x3 conv-BN layers and a shortcut (1x1 conv-BN on a change of
/// shape).
#[derive(Module, Debug)]
struct BasicBlock {
    conv1: ConvBn,
    conv2: ConvBn,
    shortcut: Option<Projection>,
    relu: Relu,
}

/// The shortcut's 1x1 projection when a block changes shape.
#[derive(Module, Debug)]
struct Projection {
    conv: Conv2d,
    bn: BatchNorm,
}

impl BasicBlock {
    fn new(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Self {
        let shortcut = (stride != 1 || c_in != c_out).then(|| {
            let conv = Conv2dConfig::new([c_in, c_out], [1, 1])
                .with_stride([stride, stride])
                .with_bias(false)
                .init(device);
            Projection { conv, bn: BatchNormConfig::new(c_out).init(device) }
        });
        Self {
            conv1: ConvBn::new(c_in, c_out, stride, device),
            conv2: ConvBn::new(c_out, c_out, 1, device),
            shortcut,
            relu: Relu::new(),
        }
    }

    /// # Shapes
    /// - `x`: `[N, C_in, H, W]` → `[N, C_out, H / s, W / s]`
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.shortcut {
            Some(p) => p.bn.forward(crate::model::precision::conv2d(&p.conv, x.clone())),
            None => x.clone(),
        };
        let y = self.conv2.forward(self.relu.forward(self.conv1.forward(x)));
        self.relu.forward(y + identity)
    }
}

/// The camera branch's image encoder.
#[derive(Module, Debug)]
pub struct ImageEncoder {
    stem: ConvBn,
    blocks: Vec<BasicBlock>,
    relu: Relu,
}

impl ImageEncoder {
    /// Encodes images.
    ///
    /// # Shapes
    /// - `images`: `[N, C_in, H, W]`
    /// - output: `[N, width * 2^(stages - 1), ceil(H / stride), ceil(W / stride)]`
    pub fn forward(&self, images: Tensor<4>) -> Tensor<4> {
        let x = self.relu.forward(self.stem.forward(images));
        self.blocks.iter().fold(x, |x, block| block.forward(x))
    }
}
