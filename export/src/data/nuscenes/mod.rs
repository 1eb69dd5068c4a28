//! The nuScenes dataset layout: tables and the keyframe loader.

pub mod loader;
pub mod tables;

pub use loader::{NuScenesDataset, NuScenesOptions};
