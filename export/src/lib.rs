//! Training, data and ONNX export for lidar2map (Burn 0.22, CPU `flex` backend).
//!
//! - [`model`]: the student network (pillar encoder + BEV-FPD) and its configurations;
//! - [`teacher`]: the camera+LiDAR teacher (Lift-Splat camera branch, PGF²M fusion);
//! - [`distill`]: the tree filter and the losses (segmentation, feature and logit distillation);
//! - [`data`]: nuScenes-layout and Argoverse 2 loaders, HDMapNet ground truth;
//! - [`train`]: the training loop (presets, prepared-data cache, checkpoints, validation);
//! - [`onnx`]: export to the ONNX contract of `lidar2map::model_meta`, FP16, verification.

/// The Burn version this crate is built on, for dependants that need tensors or devices.
pub use burn;

pub mod data;
pub mod distill;
pub mod model;
pub mod onnx;
pub mod teacher;
pub mod train;
