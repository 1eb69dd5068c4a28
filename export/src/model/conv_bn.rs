//! The convolution + batch-norm unit every BEV layer of the student is built from.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

/// Configuration of a [`ConvBn`]: a bias-free `kernel x kernel` convolution with "same"-style
/// padding (`kernel / 2`) followed by batch normalization.
#[derive(Config, Debug)]
pub struct ConvBnConfig {
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Square kernel size (odd).
    #[config(default = 3)]
    pub kernel: usize,
    /// Stride along both axes.
    #[config(default = 1)]
    pub stride: usize,
}

impl ConvBnConfig {
    /// Creates the unit on `device`.
    pub fn init(&self, device: &Device) -> ConvBn {
        let pad = self.kernel / 2;
        let conv = Conv2dConfig::new([self.channels_in, self.channels_out], [self.kernel, self.kernel])
            .with_stride([self.stride, self.stride])
            .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
            .with_bias(false)
            .init(device);
        ConvBn { conv, bn: BatchNormConfig::new(self.channels_out).init(device) }
    }
}

/// Convolution followed by batch normalization (no activation; see [`ConvBn::forward_relu`]).
#[derive(Module, Debug)]
pub struct ConvBn {
    /// The convolution (no bias: the batch norm's shift replaces it).
    pub conv: Conv2d,
    /// The batch normalization.
    pub bn: BatchNorm,
}

impl ConvBn {
    /// Convolution then batch norm.
    ///
    /// # Shapes
    /// - `x`: `[batch, channels_in, height, width]`
    /// - output: `[batch, channels_out, ceil(height / stride), ceil(width / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(crate::model::precision::conv2d(&self.conv, x))
    }

    /// Convolution, batch norm, then ReLU.
    ///
    /// # Shapes
    /// - `x`: `[batch, channels_in, height, width]`
    /// - output: `[batch, channels_out, ceil(height / stride), ceil(width / stride)]`
    pub fn forward_relu(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.forward(x))
    }
}

/// Builds a chain of [`ConvBn`] units: the first goes `channels_in -> channels_out` with
/// `first_stride`, the others `channels_out -> channels_out` with stride 1.
pub fn conv_bn_chain(
    channels_in: usize,
    channels_out: usize,
    count: usize,
    first_stride: usize,
    device: &Device,
) -> Vec<ConvBn> {
    (0..count)
        .map(|i| {
            let (cin, stride) = if i == 0 { (channels_in, first_stride) } else { (channels_out, 1) };
            ConvBnConfig::new(cin, channels_out).with_stride(stride).init(device)
        })
        .collect()
}

/// Runs a chain of [`ConvBn`] units, each followed by ReLU.
///
/// # Shapes
/// - `x`: `[batch, channels_in, height, width]`
/// - output: `[batch, channels_out, height / first_stride, width / first_stride]` (rounded up)
pub fn forward_chain(chain: &[ConvBn], x: Tensor<4>) -> Tensor<4> {
    chain.iter().fold(x, |x, unit| unit.forward_relu(x))
}
