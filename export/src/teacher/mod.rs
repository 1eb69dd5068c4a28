//! The camera + LiDAR teacher of the online distillation (training only).
//!
//! - [`image_encoder`]: a small ResNet-style image encoder trained from scratch.
//! - [`frustum`]: camera geometry and the precomputed frustum-point → BEV-cell index.
//! - [`camera_lss`]: the Lift-Splat-Shoot camera branch (depth distribution × context, lifted
//!   along each camera ray and summed into the BEV grid).
//! - [`pgf2m`]: the position-guided feature fusion of camera and LiDAR BEV features.
//! - [`decoder`]: the interface of the BEV decoder (the student's BEV-FPD) the teacher runs on
//!   its fused feature.
//! - [`teacher`]: the whole teacher.
//!
//! The teacher takes the LiDAR BEV feature from the student's pillar encoder (one shared
//! LiDAR backbone, as in the paper's framework figure), so it has no LiDAR encoder of its own.

pub mod camera_lss;
pub mod decoder;
pub mod frustum;
pub mod image_encoder;
pub mod pgf2m;
#[allow(clippy::module_inception)]
pub mod teacher;

pub use camera_lss::{CameraLss, CameraLssConfig};
pub use decoder::{BevDecoder, DecoderOutput};
pub use frustum::{CameraGeometry, FrustumConfig, SplatIndex};
pub use image_encoder::{ImageEncoder, ImageEncoderConfig};
pub use pgf2m::{Pgf2m, Pgf2mConfig};
pub use teacher::{Teacher, TeacherConfig, TeacherOutput};
