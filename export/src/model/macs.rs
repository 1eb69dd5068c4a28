//! Compute cost of a student, counted analytically from its [`StudentConfig`]: multiply-
//! accumulates (MACs) of every convolution and linear layer, and their parameter count.
//!
//! The count walks the same layer list as [`StudentConfig::init`] (pillar encoder, BEV-FPD stem,
//! stages and head) with the output size of each convolution from its stride and padding
//! (`out = (in + 2 * (k / 2) - k) / stride + 1`). Batch norms, ReLUs, additions, resizes and the
//! scatter-mean are not counted (they are memory-bound, not MACs). A FLOP is 2 MACs.
//! The test checks the counted parameters against the Burn model's, so a change to the
//! architecture that this file misses fails there.

use serde::Serialize;

use super::pillar_net::POINT_FEATURE_COUNT;
use super::StudentConfig;

/// MACs and parameters of one part of the student.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PartCost {
    /// Multiply-accumulates per frame.
    pub macs: u64,
    /// Trainable parameters (weights, biases, batch-norm scale and shift).
    pub params: u64,
}

impl PartCost {
    fn add(&mut self, other: PartCost) {
        self.macs += other.macs;
        self.params += other.params;
    }
}

/// The cost of a student per frame.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct StudentCost {
    /// The per-point embedding (15 -> point channels), for the given number of points.
    pub point_embedding: PartCost,
    /// The pillar encoder's convolutions (blocks, up-branches, neck).
    pub pillar_encoder: PartCost,
    /// The BEV-FPD's stem and stages.
    pub fpd_pyramid: PartCost,
    /// The BEV-FPD's full-resolution head and classifier.
    pub fpd_head: PartCost,
}

impl StudentCost {
    /// Total MACs per frame.
    pub fn macs(&self) -> u64 {
        self.parts().iter().map(|p| p.macs).sum()
    }

    /// Total trainable parameters.
    pub fn params(&self) -> u64 {
        self.parts().iter().map(|p| p.params).sum()
    }

    /// Total GFLOPs per frame (2 FLOPs per MAC).
    pub fn gflops(&self) -> f64 {
        2.0 * self.macs() as f64 * 1e-9
    }

    fn parts(&self) -> [&PartCost; 4] {
        [&self.point_embedding, &self.pillar_encoder, &self.fpd_pyramid, &self.fpd_head]
    }
}

/// A feature-map size, rows x cols.
#[derive(Clone, Copy)]
struct Size(u64, u64);

/// A `k x k` convolution (padding `k / 2`, no bias) followed by a batch norm, on `input`;
/// returns its cost and output size.
fn conv_bn(
    input: Size,
    channels_in: usize,
    channels_out: usize,
    kernel: u64,
    stride: u64,
) -> (PartCost, Size) {
    let pad = kernel / 2;
    let out = |n: u64| (n + 2 * pad - kernel) / stride + 1;
    let size = Size(out(input.0), out(input.1));
    let weights = (channels_in * channels_out) as u64 * kernel * kernel;
    let cost = PartCost { macs: weights * size.0 * size.1, params: weights + 2 * channels_out as u64 };
    (cost, size)
}

/// Cost of `config`'s student for a frame of `points` points (pillarized points fed to the
/// model; the reference budget is 81,920).
pub fn student_cost(config: &StudentConfig, points: usize) -> StudentCost {
    let w = &config.widths;
    let full = Size(config.grid.rows() as u64, config.grid.cols() as u64);
    let mut cost = StudentCost {
        point_embedding: PartCost {
            macs: (points * POINT_FEATURE_COUNT * w.point) as u64,
            // Linear weight and bias, then the batch norm.
            params: (POINT_FEATURE_COUNT * w.point + w.point + 2 * w.point) as u64,
        },
        ..StudentCost::default()
    };

    // Pillar encoder: blocks of 2, 3, 3 convolutions (the first of blocks 2 and 3 at stride 2).
    let [c1, c2, c3] = w.blocks;
    let mut size = full;
    let mut channels = w.point;
    for (i, (&out, count)) in w.blocks.iter().zip([2, 3, 3]).enumerate() {
        for j in 0..count {
            let stride = if j == 0 && i > 0 { 2 } else { 1 };
            let (c, s) = conv_bn(size, channels, out, 3, stride);
            cost.pillar_encoder.add(c);
            size = s;
            channels = out;
        }
    }
    // Up-branches run at the full grid (blocks 2 and 3 are resized first), then the neck.
    for c in [c1, c2, c3] {
        cost.pillar_encoder.add(conv_bn(full, c, c, 3, 1).0);
    }
    let [n1, n2] = w.neck;
    cost.pillar_encoder.add(conv_bn(full, c1 + c2 + c3, n1, 3, 1).0);
    cost.pillar_encoder.add(conv_bn(full, n1, n2, 3, 1).0);

    // BEV-FPD: 7x7 stride-2 stem, then stages of two basic blocks.
    let (stem, mut size) = conv_bn(full, n2, w.fpd_stem, 7, 2);
    cost.fpd_pyramid.add(stem);
    let mut channels = w.fpd_stem;
    let stages = w.fpd_stages.iter().take(config.fpd_layers);
    for (i, &out) in stages.clone().enumerate() {
        let stride = if i == 0 { 1 } else { 2 };
        // Block 1: conv (strided), conv, and a 1x1 projection when the shape changes.
        let (a, s) = conv_bn(size, channels, out, 3, stride);
        cost.fpd_pyramid.add(a);
        cost.fpd_pyramid.add(conv_bn(s, out, out, 3, 1).0);
        if stride != 1 || channels != out {
            cost.fpd_pyramid.add(conv_bn(size, channels, out, 1, stride).0);
        }
        // Block 2: two convs.
        for _ in 0..2 {
            cost.fpd_pyramid.add(conv_bn(s, out, out, 3, 1).0);
        }
        size = s;
        channels = out;
    }
    let concat: usize = stages.sum();
    let [h1, h2] = w.fpd_head;
    cost.fpd_head.add(conv_bn(full, concat, h1, 3, 1).0);
    cost.fpd_head.add(conv_bn(full, h1, h2, 3, 1).0);
    let classes = config.classes.len();
    let classifier_weights = (h2 * classes) as u64;
    cost.fpd_head.add(PartCost {
        macs: classifier_weights * full.0 * full.1,
        params: classifier_weights + classes as u64,
    });
    cost
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::params::trainable_params;
    use crate::model::StudentWidths;

    /// The counted parameters equal the Burn model's: the count walks the real architecture.
    #[test]
    fn counted_parameters_match_the_model() {
        let device = burn::prelude::Device::flex();
        for config in [StudentConfig::cpu_small(), StudentConfig::edge(), {
            let mut c = StudentConfig::vehicle_setting_2();
            c.widths = StudentWidths::cpu_small();
            c.fpd_layers = 6;
            c
        }] {
            let model = config.init(&device).unwrap();
            assert_eq!(student_cost(&config, 1000).params(), trainable_params(&model) as u64, "{config:?}");
        }
    }

    /// The map setting matches the reference facts: about 39.9M parameters and 600 GMAC
    /// (pillar encoder about 190 GMAC); the 3-layer vehicle student about 8.5M parameters.
    #[test]
    fn map_setting_is_about_600_gmac() {
        let cost = student_cost(&StudentConfig::map_setting(), 81_920);
        let gmac = cost.macs() as f64 * 1e-9;
        assert!((580.0..620.0).contains(&gmac), "{gmac} GMAC");
        let encoder = cost.pillar_encoder.macs as f64 * 1e-9;
        assert!((180.0..200.0).contains(&encoder), "{encoder} GMAC");
        let params = cost.params() as f64 * 1e-6;
        assert!((39.0..41.0).contains(&params), "{params}M");
        let vehicle = student_cost(&StudentConfig::vehicle_setting_2(), 81_920).params() as f64 * 1e-6;
        assert!((8.0..9.0).contains(&vehicle), "{vehicle}M");
    }
}
