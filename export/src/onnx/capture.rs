//! Capturing the student's forward pass with `burn-onnx`'s `OnnxExporter` (opset 18, embedded
//! weights, dynamic point axis).

use burn::prelude::*;
use burn::tensor::DType;
use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};
use lidar2map::{Error, Result};
use onnx_ir::{Message, ModelProto};

use crate::model::pillar_net::POINT_FEATURE_COUNT;
use crate::model::Student;

/// Point counts of the two captures. Odd primes, so no static dimension of the network can
/// coincide with them in both captures and be mistaken for the dynamic axis.
pub const CAPTURE_POINTS: [usize; 2] = [1009, 2003];

/// Captures `model.forward` and returns the raw exported protobuf (automatic names, FP32).
pub fn capture_student(model: &Student) -> Result<ModelProto> {
    let device = Device::flex();
    let (rows, cols) = model.grid_shape();
    let inputs = |n: usize| {
        let features: Vec<f32> = (0..n * POINT_FEATURE_COUNT).map(|i| ((i % 97) as f32) * 0.01).collect();
        let cells = (rows * cols).max(1);
        let index: Vec<i64> = (0..n).map(|i| ((i * 7919) % cells) as i64).collect();
        (
            Tensor::<2>::from_data(TensorData::new(features, [n, POINT_FEATURE_COUNT]), &device),
            Tensor::<2, Int>::from_data(TensorData::new(index, [n, 1]), (&device, DType::I64)),
        )
    };
    let specs = [
        InputSpec::new([AxisSpec::dynamic("n"), AxisSpec::Static]),
        InputSpec::new([AxisSpec::dynamic("n"), AxisSpec::Static]),
    ];
    let onnx = OnnxExporter::new()
        .export_dynamic(
            model,
            inputs(CAPTURE_POINTS[0]),
            inputs(CAPTURE_POINTS[1]),
            &specs,
            |m: &Student, (features, index): (Tensor<2>, Tensor<2, Int>)| m.forward(features, index),
        )
        .map_err(|e| Error::Internal(format!("burn-onnx export of the student: {e}")))?;
    ModelProto::parse_from_bytes(onnx.as_bytes())
        .map_err(|e| Error::Internal(format!("re-reading the exported protobuf: {e}")))
}
