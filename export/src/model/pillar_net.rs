//! The pillar encoder (HDMapNet-LiDAR style): a per-point MLP, a dynamic scatter-mean into the
//! BEV grid, and a three-block convolutional backbone with an up-sampling neck.
//!
//! The scatter-mean is written in the one form `burn-onnx` 0.22 captures with a dynamic point
//! count (see the project facts): point embeddings `[N, C]` are flattened, indexed channel-major
//! (`c * cells + cell`) and scatter-added into a zero vector built from data; counts are
//! scatter-added the same way and the denominator is `count + relu(1 - count)`, which equals
//! `max(count, 1)` for integer counts. No `zeros`, `expand`, `transpose`, clamp or int/float cast
//! is used on the export path.

use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;
use burn::tensor::IndexingUpdateOp;

use super::conv_bn::{conv_bn_chain, forward_chain, ConvBn, ConvBnConfig};
use super::resize::{resize_bilinear, Corners};

/// Number of per-point input features (see `lidar2map::model_meta::POINT_FEATURES`).
pub const POINT_FEATURE_COUNT: usize = 15;

/// Configuration of a [`PillarNet`].
#[derive(Config, Debug)]
pub struct PillarNetConfig {
    /// BEV grid rows (y cells).
    pub rows: usize,
    /// BEV grid columns (x cells).
    pub cols: usize,
    /// Channels of the per-point embedding and of the raw pillar BEV map (reference: 64).
    #[config(default = 64)]
    pub point_channels: usize,
    /// Channels of block1 (full resolution), block2 (1/2) and block3 (1/4); reference 64, 128, 256.
    #[config(default = "[64, 128, 256]")]
    pub block_channels: [usize; 3],
    /// Channels of the two neck convolutions after the concatenation; the last is the encoder's
    /// output width C (reference 256, 128).
    #[config(default = "[256, 128]")]
    pub neck_channels: [usize; 2],
}

impl PillarNetConfig {
    /// Creates the encoder on `device`.
    pub fn init(&self, device: &Device) -> PillarNet {
        let [c1, c2, c3] = self.block_channels;
        let [n1, n2] = self.neck_channels;
        PillarNet {
            point_linear: LinearConfig::new(POINT_FEATURE_COUNT, self.point_channels).init(device),
            point_bn: BatchNormConfig::new(self.point_channels).init(device),
            block1: conv_bn_chain(self.point_channels, c1, 2, 1, device),
            block2: conv_bn_chain(c1, c2, 3, 2, device),
            block3: conv_bn_chain(c2, c3, 3, 2, device),
            up1: ConvBnConfig::new(c1, c1).init(device),
            up2: ConvBnConfig::new(c2, c2).init(device),
            up3: ConvBnConfig::new(c3, c3).init(device),
            neck: vec![
                ConvBnConfig::new(c1 + c2 + c3, n1).init(device),
                ConvBnConfig::new(n1, n2).init(device),
            ],
            rows: self.rows,
            cols: self.cols,
        }
    }
}

/// What [`PillarNet::forward`] returns.
#[derive(Debug, Clone)]
pub struct PillarNetOutput {
    /// The raw scatter-mean pillar map, `[batch, point_channels, rows, cols]` (the low-level
    /// guide of the tree-filter distillation).
    pub pillar_bev: Tensor<4>,
    /// The encoder's output, `[batch, neck_channels[1], rows, cols]` (the BEV-FPD's input).
    pub bev: Tensor<4>,
}

/// The pillar encoder.
#[derive(Module, Debug)]
pub struct PillarNet {
    /// Per-point 15 -> C linear layer (a 1x1 convolution over points).
    pub point_linear: Linear,
    /// Batch norm over the point embeddings.
    pub point_bn: BatchNorm,
    /// Two 3x3 convolutions at full resolution.
    pub block1: Vec<ConvBn>,
    /// Three 3x3 convolutions, the first with stride 2.
    pub block2: Vec<ConvBn>,
    /// Three 3x3 convolutions, the first with stride 2.
    pub block3: Vec<ConvBn>,
    /// 3x3 convolution on block1's output (x1).
    pub up1: ConvBn,
    /// 3x3 convolution on block2's output up-sampled to full resolution (x2).
    pub up2: ConvBn,
    /// 3x3 convolution on block3's output up-sampled to full resolution (x4).
    pub up3: ConvBn,
    /// Two 3x3 convolutions on the concatenation of the up-branches.
    pub neck: Vec<ConvBn>,
    /// Grid rows.
    pub rows: usize,
    /// Grid columns.
    pub cols: usize,
}

impl PillarNet {
    /// Encodes one frame's points.
    ///
    /// # Shapes
    /// - `point_features`: `[N, 15]`
    /// - `cell_index`: `[N, 1]`, flat cell `row * cols + col`, each in `0..rows * cols`
    /// - output: see [`PillarNetOutput`] with `batch = 1`
    pub fn forward(&self, point_features: Tensor<2>, cell_index: Tensor<2, Int>) -> PillarNetOutput {
        self.forward_batch(point_features, cell_index, 1)
    }

    /// Encodes the points of `batch` frames at once (training).
    ///
    /// `cell_index` is `frame * rows * cols + row * cols + col`; all frames' points are
    /// concatenated along N (the point batch norm sees them together). `batch = 1` is the
    /// export path; `batch > 1` uses a dimension swap the ONNX exporter cannot capture.
    ///
    /// # Shapes
    /// - `point_features`: `[N, 15]`
    /// - `cell_index`: `[N, 1]`, each in `0..batch * rows * cols`
    /// - output: see [`PillarNetOutput`]
    pub fn forward_batch(
        &self,
        point_features: Tensor<2>,
        cell_index: Tensor<2, Int>,
        batch: usize,
    ) -> PillarNetOutput {
        let embed = relu(self.point_bn.forward(self.point_linear.forward(point_features)));
        let pillar_bev = self.scatter_mean(embed, cell_index, batch);
        let x1 = forward_chain(&self.block1, pillar_bev.clone());
        let x2 = forward_chain(&self.block2, x1.clone());
        let x3 = forward_chain(&self.block3, x2.clone());
        let (rows, cols) = (self.rows, self.cols);
        let up = Tensor::cat(
            vec![
                self.up1.forward_relu(x1),
                self.up2.forward_relu(resize_bilinear(x2, [rows, cols], Corners::Aligned)),
                self.up3.forward_relu(resize_bilinear(x3, [rows, cols], Corners::Aligned)),
            ],
            1,
        );
        let bev = forward_chain(&self.neck, up);
        PillarNetOutput { pillar_bev, bev }
    }

    /// Scatter-mean of point embeddings into the BEV grid.
    ///
    /// # Shapes
    /// - `embed`: `[N, C]`
    /// - `cell_index`: `[N, 1]`, each in `0..batch * rows * cols`
    /// - output: `[batch, C, rows, cols]`; empty cells are 0
    fn scatter_mean(&self, embed: Tensor<2>, cell_index: Tensor<2, Int>, batch: usize) -> Tensor<4> {
        let [_, channels] = embed.dims();
        let device = embed.device();
        let slots = batch * self.rows * self.cols;
        // Channel-major flat index c * slots + cell, built by broadcasting [N, 1] + [1, C]; the
        // constant takes the input's int dtype (the capture rejects a mixed-dtype add).
        let offsets: Vec<i64> = (0..channels).map(|c| (c * slots) as i64).collect();
        let offsets = Tensor::<2, Int>::from_data(
            TensorData::new(offsets, [1, channels]),
            (&device, cell_index.dtype()),
        );
        let index = (cell_index + offsets).reshape([-1]);
        let values = embed.reshape([-1]);
        let ones = values.clone().mul_scalar(0.0).add_scalar(1.0);
        // The target is built from data (an initializer), not `zeros` (not provably static).
        let zeros = Tensor::<1>::from_data(
            TensorData::new(vec![0.0f32; channels * slots], [channels * slots]),
            &device,
        );
        let sums = zeros.clone().scatter(0, index.clone(), values, IndexingUpdateOp::Add);
        let counts = zeros.scatter(0, index, ones, IndexingUpdateOp::Add);
        let denominator = counts.clone() + relu(counts.neg().add_scalar(1.0));
        let mean = sums / denominator;
        if batch == 1 {
            mean.reshape([1, channels, self.rows, self.cols])
        } else {
            mean.reshape([channels, batch, self.rows, self.cols]).swap_dims(0, 1)
        }
    }
}
