//! Training, data and ONNX export for lidar2map (Burn 0.22, CPU `flex` backend).

pub mod data;
pub mod distill;
pub mod teacher;
