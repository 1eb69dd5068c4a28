//! The BEV decoder interface the teacher runs on its fused feature.
//!
//! The teacher has its own BEV-FPD and head, of the same architecture as the student's
//! (`lidar2map_export::model::fpd::Fpd`). The teacher is generic over this trait so that it
//! uses that one implementation; `Fpd` implements it where it is defined.

use burn::module::Module;
use burn::tensor::Tensor;

/// What a BEV decoder returns.
#[derive(Clone, Debug)]
pub struct DecoderOutput {
    /// The feature levels used by the feature distillation (for the BEV-FPD: its input, the
    /// stem and every stage), `[B, C_i, H_i, W_i]` each.
    pub levels: Vec<Tensor<4>>,
    /// Class logits at the full grid, `[B, K, H, W]`.
    pub logits: Tensor<4>,
}

/// A BEV decoder: a BEV feature map in, feature levels and class logits out.
pub trait BevDecoder: Module {
    /// Decodes a BEV feature map.
    ///
    /// # Shapes
    /// - `bev`: `[B, C_in, H, W]`
    /// - output levels: `[B, C_i, H_i, W_i]`; output logits: `[B, K, H, W]`
    fn decode(&self, bev: Tensor<4>) -> DecoderOutput;
}
