//! Feeding the model and reading its output: FP32 or FP16 (`half::f16`) tensors.

use std::path::Path;

use half::f16;
use half::slice::HalfFloatSliceExt;
use ort::session::Session;
use ort::value::{Tensor, TensorElementType, TensorRef};

use super::contract;
use crate::error::{Error, Result};
use crate::model_meta::{
    ModelMeta, Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS, POINT_FEATURES,
};

/// Checks the two inputs before they reach ONNX Runtime.
///
/// # Shapes
/// - `point_features`: `[N, 15]`, row-major.
/// - `point_cell_index`: `[N]` (fed as `[N, 1]`), each in `0 .. cells`.
///
/// # Errors
/// [`Error::InvalidArgument`] naming the first inconsistency.
pub(crate) fn check_inputs(point_features: &[f32], point_cell_index: &[i64], cells: usize) -> Result<()> {
    let width = POINT_FEATURES.len();
    let n = point_cell_index.len();
    if point_features.len() != n * width {
        return Err(Error::InvalidArgument(format!(
            "point features: expected {} values ({n} points x {width} features), found {}",
            n * width,
            point_features.len()
        )));
    }
    if let Some((i, v)) =
        point_cell_index.iter().enumerate().find(|(_, &v)| v < 0 || v as u64 >= cells as u64)
    {
        return Err(Error::InvalidArgument(format!(
            "point cell index {i}: expected 0 .. {cells} (the model's grid), found {v}"
        )));
    }
    if let Some(i) = point_features.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidArgument(format!(
            "point features: point {} feature {} ({}) is not finite",
            i / width,
            i % width,
            POINT_FEATURES.get(i % width).copied().unwrap_or("?")
        )));
    }
    Ok(())
}

/// Runs one inference and returns the logits as f32, `[classes, rows, cols]`.
///
/// # Shapes
/// - `point_features`: `[N, 15]`; `point_cell_index`: `[N]`.
/// - returns `[classes, rows, cols]` (the output's batch axis of 1 dropped).
pub(crate) fn run(
    path: &Path,
    meta: &ModelMeta,
    session: &mut Session,
    point_features: &[f32],
    point_cell_index: &[i64],
) -> Result<Vec<f32>> {
    let n = point_cell_index.len();
    let width = POINT_FEATURES.len();
    let ort_err = |what: &str, e: ort::Error| Error::Inference(format!("{}: {what}: {e}", path.display()));
    let index = TensorRef::from_array_view(([n, 1usize], point_cell_index))
        .map_err(|e| ort_err("cell index tensor", e))?;
    let outputs = match meta.precision {
        Precision::Fp32 => {
            let features = TensorRef::from_array_view(([n, width], point_features))
                .map_err(|e| ort_err("feature tensor", e))?;
            session.run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index])
        }
        Precision::Fp16 => {
            let mut halves = vec![f16::ZERO; point_features.len()];
            // Vectorised (F16C where the CPU has it), rounding to nearest even as `from_f32`.
            halves.convert_from_f32_slice(point_features);
            let features =
                Tensor::from_array(([n, width], halves)).map_err(|e| ort_err("feature tensor", e))?;
            session.run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index])
        }
    }
    .map_err(|e| ort_err("run", e))?;
    let logits = outputs
        .get(OUTPUT_LOGITS)
        .ok_or_else(|| Error::Inference(format!("{}: no output named {OUTPUT_LOGITS}", path.display())))?;
    let shape: Vec<i64> = match logits.dtype().tensor_shape() {
        Some(s) => s.iter().copied().collect(),
        None => {
            return Err(Error::Inference(format!(
                "{}: output {OUTPUT_LOGITS} is not a tensor",
                path.display()
            )))
        }
    };
    if shape.as_slice() != contract::expected_output_dims(meta) {
        return Err(contract::output_shape_mismatch(path, meta, &shape));
    }
    let values = match logits.dtype().tensor_type() {
        Some(TensorElementType::Float32) => {
            logits.try_extract_tensor::<f32>().map_err(|e| ort_err("reading logits", e))?.1.to_vec()
        }
        Some(TensorElementType::Float16) => {
            let halves = logits.try_extract_tensor::<f16>().map_err(|e| ort_err("reading logits", e))?.1;
            let mut values = vec![0f32; halves.len()];
            halves.convert_to_f32_slice(&mut values);
            values
        }
        other => {
            return Err(Error::Inference(format!(
                "{}: output {OUTPUT_LOGITS}: expected f32 or f16, found {other:?}",
                path.display()
            )))
        }
    };
    Ok(values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_checked_before_the_run() {
        let ok = vec![0f32; 30];
        check_inputs(&ok, &[0, 5], 6).unwrap();
        let e = check_inputs(&ok[..29], &[0, 5], 6).unwrap_err().to_string();
        assert!(e.contains("expected 30") && e.contains("found 29"), "{e}");
        let e = check_inputs(&ok, &[0, 6], 6).unwrap_err().to_string();
        assert!(e.contains("index 1") && e.contains("found 6"), "{e}");
        let mut bad = ok.clone();
        bad[15 + 4] = f32::INFINITY;
        let e = check_inputs(&bad, &[0, 1], 6).unwrap_err().to_string();
        assert!(e.contains("point 1 feature 4 (time_lag_s)"), "{e}");
    }
}
