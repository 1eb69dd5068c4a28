//! # lidar2map
//!
//! LiDAR-only semantic road maps on vehicles, after LiDAR2Map (CVPR 2023).
//!
//! The data flows one way:
//! points ([`points`], [`sweeps`]) → pillars ([`pillars`], on a [`grid::GridSpec`]) →
//! local map ([`engine`], [`local_map`]) → global map ([`global_map`]).

pub mod engine;
pub mod error;
mod fast_math;
pub mod global_map;
pub mod grid;
mod halves;
pub mod local_map;
pub mod metrics;
pub mod model_meta;
pub mod pillars;
pub mod points;
pub mod pose;
#[cfg(feature = "render")]
pub mod render;
#[cfg(target_arch = "x86_64")]
mod simd512;
pub mod sweeps;
#[cfg(test)]
mod test_data;

pub use error::{Error, ErrorCode, Result};
pub use grid::GridSpec;
pub use points::{read_points, Point, PointCloud, PointFormat};
