//! Feeding the model and reading its output: FP32 or FP16 (`half::f16`) tensors.

use std::path::Path;
use std::time::{Duration, Instant};

use half::f16;
use half::slice::HalfFloatSliceExt;
use ort::session::SessionOutputs;
use ort::value::{DynValueRef, TensorElementType, TensorRef};

use super::contract;
use super::pool::SessionSlot;
use crate::error::{Error, Result};
use crate::halves;
use crate::model_meta::{
    ModelMeta, Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS, POINT_FEATURES,
};
use crate::pillars::Pillars;

/// Point features, `[N, 15]` row-major, as f32 or as f16.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Features<'a> {
    F32(&'a [f32]),
    F16(&'a [f16]),
}

impl<'a> Features<'a> {
    /// The features of `pillars`: f16 when the pillarizer wrote f16, else f32.
    pub(crate) fn of(pillars: &'a Pillars) -> Features<'a> {
        if pillars.features.is_empty() && !pillars.features_f16.is_empty() {
            Features::F16(&pillars.features_f16)
        } else {
            Features::F32(&pillars.features)
        }
    }

    fn len(&self) -> usize {
        match self {
            Features::F32(v) => v.len(),
            Features::F16(v) => v.len(),
        }
    }

    /// The first NaN or infinite value: its position and value.
    fn first_non_finite(&self) -> Option<(usize, f32)> {
        match self {
            Features::F32(v) => v.iter().position(|v| !v.is_finite()).map(|i| (i, v[i])),
            Features::F16(v) => v.iter().position(|v| !v.is_finite()).map(|i| (i, v[i].to_f32())),
        }
    }
}

/// Checks the two inputs before they reach ONNX Runtime.
///
/// # Shapes
/// - `point_features`: `[N, 15]`, row-major.
/// - `point_cell_index`: `[N]` (fed as `[N, 1]`), each in `0 .. cells`.
///
/// # Errors
/// [`Error::InvalidArgument`] naming the first inconsistency.
pub(crate) fn check_inputs(
    point_features: Features<'_>,
    point_cell_index: &[i64],
    cells: usize,
) -> Result<()> {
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
    if let Some((i, v)) = point_features.first_non_finite() {
        return Err(Error::InvalidArgument(format!(
            "point features: point {} feature {} ({}) is not finite ({v})",
            i / width,
            i % width,
            POINT_FEATURES.get(i % width).copied().unwrap_or("?")
        )));
    }
    Ok(())
}

/// Runs one inference on `slot`'s session and returns the logits as f32,
/// `[classes, rows, cols]`, with the time spent inside `Session::run`. FP16 models given f32
/// features get them converted into the slot's buffer; f16 features go in as they are.
///
/// # Errors
/// [`Error::InvalidArgument`] for f16 features and an FP32 model; [`Error::Inference`] and
/// [`Error::ModelMismatch`] as [`crate::engine::Engine::run_model_inputs`].
///
/// # Shapes
/// - `point_features`: `[N, 15]`; `point_cell_index`: `[N]`.
/// - returns `[classes, rows, cols]` (the output's batch axis of 1 dropped).
pub(crate) fn run(
    path: &Path,
    meta: &ModelMeta,
    slot: &mut SessionSlot,
    point_features: Features<'_>,
    point_cell_index: &[i64],
) -> Result<(Vec<f32>, Duration)> {
    let n = point_cell_index.len();
    let width = POINT_FEATURES.len();
    let ort_err = |what: &str, e: ort::Error| Error::Inference(format!("{}: {what}: {e}", path.display()));
    let index = TensorRef::from_array_view(([n, 1usize], point_cell_index))
        .map_err(|e| ort_err("cell index tensor", e))?;
    let SessionSlot { session, features_f16 } = slot;
    let timed_run = |features: Result<DynValueRef<'_>>| -> Result<(SessionOutputs<'_>, Duration)> {
        let t = Instant::now();
        let outputs = session
            .run(ort::inputs![INPUT_POINT_FEATURES => features?, INPUT_POINT_CELL_INDEX => index])
            .map_err(|e| ort_err("run", e))?;
        Ok((outputs, t.elapsed()))
    };
    let feature_tensor = |e| ort_err("feature tensor", e);
    let (outputs, session_run) = match (meta.precision.io(), point_features) {
        // `io()` is FP32 for INT8 models too (f32 inputs and outputs around the QDQ graph).
        (Precision::Fp32 | Precision::Int8, Features::F32(values)) => timed_run(
            TensorRef::from_array_view(([n, width], values)).map(|t| t.into_dyn()).map_err(feature_tensor),
        )?,
        (Precision::Fp16, given) => {
            let values = match given {
                Features::F16(values) => values,
                Features::F32(values) => {
                    halves::convert_into(values, features_f16);
                    features_f16.as_slice()
                }
            };
            timed_run(
                TensorRef::from_array_view(([n, width], values))
                    .map(|t| t.into_dyn())
                    .map_err(feature_tensor),
            )?
        }
        (_, Features::F16(_)) => {
            return Err(Error::InvalidArgument(format!(
                "{}: f16 point features for an {} model (pillarize with f32 features)",
                path.display(),
                meta.precision.as_str().to_uppercase()
            )))
        }
    };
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
    Ok((values, session_run))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inputs_are_checked_before_the_run() {
        let ok = vec![0f32; 30];
        check_inputs(Features::F32(&ok), &[0, 5], 6).unwrap();
        let e = check_inputs(Features::F32(&ok[..29]), &[0, 5], 6).unwrap_err().to_string();
        assert!(e.contains("expected 30") && e.contains("found 29"), "{e}");
        let e = check_inputs(Features::F32(&ok), &[0, 6], 6).unwrap_err().to_string();
        assert!(e.contains("index 1") && e.contains("found 6"), "{e}");
        let mut bad = ok.clone();
        bad[15 + 4] = f32::INFINITY;
        let e = check_inputs(Features::F32(&bad), &[0, 1], 6).unwrap_err().to_string();
        assert!(e.contains("point 1 feature 4 (time_lag_s)"), "{e}");
    }
}
