//! Shared inputs for the criterion benchmarks.

pub mod lidar_pattern;
pub mod models;
