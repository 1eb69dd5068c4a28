//! The BEV feature pyramid decoder (BEV-FPD): a ResNet-18-style pyramid over the pillar
//! encoder's BEV map whose stage outputs are all brought back to the full grid, concatenated,
//! and decoded by a small convolutional head into class logits.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::conv_bn::{ConvBn, ConvBnConfig};
use super::resize::{resize_bilinear, Corners};

/// Largest number of pyramid stages (layer1..layer6).
pub const MAX_FPD_LAYERS: usize = 6;

/// Configuration of an [`Fpd`].
#[derive(Config, Debug)]
pub struct FpdConfig {
    /// Input channels (the pillar encoder's output width).
    pub channels_in: usize,
    /// Number of classes of the logits.
    pub classes: usize,
    /// Full-resolution grid rows.
    pub rows: usize,
    /// Full-resolution grid columns.
    pub cols: usize,
    /// Output channels of the 7x7 stride-2 stem (reference 64).
    #[config(default = 64)]
    pub stem_channels: usize,
    /// Output channels of each used stage, layer1 first (reference 64, 128, 256, 512, 512, 512
    /// truncated to the number of layers). Stage 1 has stride 1, the others stride 2.
    pub stage_channels: Vec<usize>,
    /// Channels of the head's two 3x3 convolutions (reference 256, 128).
    #[config(default = "[256, 128]")]
    pub head_channels: [usize; 2],
}

impl FpdConfig {
    /// Creates the decoder on `device`.
    pub fn init(&self, device: &Device) -> Fpd {
        let stem = ConvBnConfig::new(self.channels_in, self.stem_channels)
            .with_kernel(7)
            .with_stride(2)
            .init(device);
        let mut channels = self.stem_channels;
        let stages = self
            .stage_channels
            .iter()
            .enumerate()
            .map(|(i, &out)| {
                let stride = if i == 0 { 1 } else { 2 };
                let stage = StageConfig::new(channels, out, stride).init(device);
                channels = out;
                stage
            })
            .collect();
        let concat: usize = self.stage_channels.iter().sum();
        let [h1, h2] = self.head_channels;
        Fpd {
            stem,
            stages,
            head1: ConvBnConfig::new(concat, h1).init(device),
            head2: ConvBnConfig::new(h1, h2).init(device),
            classifier: Conv2dConfig::new([h2, self.classes], [1, 1]).init(device),
            rows: self.rows,
            cols: self.cols,
        }
    }
}

/// What [`Fpd::forward`] returns.
#[derive(Debug, Clone)]
pub struct FpdOutput {
    /// The stem's output followed by each stage's output, at their own resolutions
    /// (`[batch, channels_k, rows / 2^k', cols / 2^k']`), for feature distillation.
    pub levels: Vec<Tensor<4>>,
    /// Class logits, `[batch, classes, rows, cols]`.
    pub logits: Tensor<4>,
}

/// The BEV feature pyramid decoder.
#[derive(Module, Debug)]
pub struct Fpd {
    /// 7x7 stride-2 convolution + BN (+ ReLU in forward).
    pub stem: ConvBn,
    /// layer1..layerN, two basic blocks each.
    pub stages: Vec<Stage>,
    /// 3x3 convolution on the concatenated, up-sampled stage outputs.
    pub head1: ConvBn,
    /// Second 3x3 head convolution.
    pub head2: ConvBn,
    /// 1x1 convolution to class logits (with bias).
    pub classifier: Conv2d,
    /// Full-resolution rows.
    pub rows: usize,
    /// Full-resolution columns.
    pub cols: usize,
}

impl Fpd {
    /// Decodes a BEV feature map into class logits.
    ///
    /// # Shapes
    /// - `x`: `[batch, channels_in, rows, cols]`
    /// - output: see [`FpdOutput`]
    pub fn forward(&self, x: Tensor<4>) -> FpdOutput {
        let mut x = self.stem.forward_relu(x);
        let mut levels = vec![x.clone()];
        let mut upsampled = Vec::with_capacity(self.stages.len());
        for stage in &self.stages {
            x = stage.forward(x);
            levels.push(x.clone());
            upsampled.push(resize_bilinear(x.clone(), [self.rows, self.cols], Corners::Aligned));
        }
        let head = self.head2.forward_relu(self.head1.forward_relu(Tensor::cat(upsampled, 1)));
        FpdOutput { levels, logits: crate::model::precision::conv2d(&self.classifier, head) }
    }
}

impl crate::teacher::BevDecoder for Fpd {
    /// The teacher's decoder is the student's BEV-FPD: the levels are its input, the stem and
    /// every stage (the feature-distillation levels), the logits its head's.
    ///
    /// # Shapes
    /// - `bev`: `[batch, channels_in, rows, cols]`
    /// - output: levels `[batch, C_i, H_i, W_i]` (input first), logits `[batch, classes, rows, cols]`
    fn decode(&self, bev: Tensor<4>) -> crate::teacher::DecoderOutput {
        let out = self.forward(bev.clone());
        let mut levels = Vec::with_capacity(out.levels.len() + 1);
        levels.push(bev);
        levels.extend(out.levels);
        crate::teacher::DecoderOutput { levels, logits: out.logits }
    }
}

/// Configuration of a [`Stage`] (two ResNet basic blocks).
#[derive(Config, Debug)]
pub struct StageConfig {
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Stride of the first block.
    pub stride: usize,
}

impl StageConfig {
    /// Creates the stage on `device`.
    pub fn init(&self, device: &Device) -> Stage {
        Stage {
            blocks: vec![
                BasicBlock::new(self.channels_in, self.channels_out, self.stride, device),
                BasicBlock::new(self.channels_out, self.channels_out, 1, device),
            ],
        }
    }
}

/// One pyramid stage: two basic blocks, the first possibly strided.
#[derive(Module, Debug)]
pub struct Stage {
    /// The blocks.
    pub blocks: Vec<BasicBlock>,
}

impl Stage {
    /// Runs both blocks.
    ///
    /// # Shapes
    /// - `x`: `[batch, channels_in, h, w]`
    /// - output: `[batch, channels_out, ceil(h / stride), ceil(w / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.blocks.iter().fold(x, |x, block| block.forward(x))
    }
}

/// A ResNet basic block: two 3x3 convolutions with a residual connection, a 1x1 strided
/// projection on the shortcut when the shape changes.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 convolution (carries the stride).
    pub conv1: ConvBn,
    /// Second 3x3 convolution.
    pub conv2: ConvBn,
    /// 1x1 projection of the shortcut, present when stride != 1 or channels change.
    pub downsample: Option<ConvBn>,
}

impl BasicBlock {
    fn new(channels_in: usize, channels_out: usize, stride: usize, device: &Device) -> Self {
        let downsample = (stride != 1 || channels_in != channels_out).then(|| {
            ConvBnConfig::new(channels_in, channels_out).with_kernel(1).with_stride(stride).init(device)
        });
        BasicBlock {
            conv1: ConvBnConfig::new(channels_in, channels_out).with_stride(stride).init(device),
            conv2: ConvBnConfig::new(channels_out, channels_out).init(device),
            downsample,
        }
    }

    /// `relu(conv2(relu(conv1(x))) + shortcut(x))`.
    ///
    /// # Shapes
    /// - `x`: `[batch, channels_in, h, w]`
    /// - output: `[batch, channels_out, ceil(h / stride), ceil(w / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some(projection) => projection.forward(x.clone()),
            None => x.clone(),
        };
        relu(self.conv2.forward(self.conv1.forward_relu(x)) + shortcut)
    }
}
