//! Checking a loaded model against the SDK's contract ([`crate::model_meta`]): its metadata,
//! input and output names, element types and shapes.

use std::collections::HashMap;
use std::path::Path;

use ort::session::Session;
use ort::value::{TensorElementType, ValueType};

use super::qdq::QdqSummary;

use crate::error::{Error, Result};
use crate::model_meta::{
    ModelMeta, Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS, POINT_FEATURES,
};

/// Reads `metadata_props` from the session and parses them.
///
/// # Errors
/// [`Error::ModelMismatch`] naming the first missing or malformed key.
pub(crate) fn read_meta(path: &Path, session: &Session) -> Result<ModelMeta> {
    let metadata = session
        .metadata()
        .map_err(|e| Error::Model { path: path.to_path_buf(), what: format!("reading metadata: {e}") })?;
    let keys = metadata.custom_keys().map_err(|e| Error::Model {
        path: path.to_path_buf(),
        what: format!("reading metadata keys: {e}"),
    })?;
    let props: HashMap<String, String> =
        keys.into_iter().filter_map(|k| metadata.custom(&k).map(|v| (k, v))).collect();
    ModelMeta::from_props(path, &props)
}

/// Checks that the graph's quantization nodes agree with the metadata's precision: an INT8
/// model has `QuantizeLinear` and `DequantizeLinear` nodes, an FP32 or FP16 model has none.
///
/// # Errors
/// [`Error::ModelMismatch`] naming the precision and the node counts.
pub(crate) fn check_quantization(path: &Path, meta: &ModelMeta, found: QdqSummary) -> Result<()> {
    let int8 = meta.precision == Precision::Int8;
    let complete = found.quantize > 0 && found.dequantize > 0;
    if (int8 && complete) || (!int8 && !found.is_quantized()) {
        return Ok(());
    }
    Err(Error::ModelMismatch {
        path: path.to_path_buf(),
        field: format!(
            "QuantizeLinear / DequantizeLinear nodes (metadata lidar2map.precision = {})",
            meta.precision.as_str()
        ),
        expected: if int8 { "at least one of each (a QDQ graph)".into() } else { "none".into() },
        found: format!("{} QuantizeLinear, {} DequantizeLinear", found.quantize, found.dequantize),
    })
}

/// Whether the output's shape could be checked statically (every dimension known).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum OutputShape {
    /// All dimensions are fixed and equal the expected ones.
    Checked,
    /// Some dimensions are dynamic; the shape is checked on every run.
    Dynamic,
}

/// The float element type of the inputs and outputs of a model of `precision`.
pub(crate) fn float_type(precision: Precision) -> TensorElementType {
    match precision.io() {
        Precision::Fp16 => TensorElementType::Float16,
        Precision::Fp32 | Precision::Int8 => TensorElementType::Float32,
    }
}

/// Checks the graph's inputs and outputs against `meta`.
///
/// # Errors
/// [`Error::ModelMismatch`] naming the input or output, with expected vs found.
pub(crate) fn check_io(path: &Path, session: &Session, meta: &ModelMeta) -> Result<OutputShape> {
    let mismatch = |field: String, expected: String, found: String| Error::ModelMismatch {
        path: path.to_path_buf(),
        field,
        expected,
        found,
    };
    let float = float_type(meta.precision);
    let input_names: Vec<&str> = session.inputs().iter().map(|i| i.name()).collect();
    if input_names.len() != 2 {
        return Err(mismatch(
            "inputs".into(),
            format!("exactly [{INPUT_POINT_FEATURES}, {INPUT_POINT_CELL_INDEX}]"),
            format!("{input_names:?}"),
        ));
    }
    let features_dim = POINT_FEATURES.len() as i64;
    for (name, ty, dims) in [
        (INPUT_POINT_FEATURES, float, [-1, features_dim]),
        (INPUT_POINT_CELL_INDEX, TensorElementType::Int64, [-1, 1]),
    ] {
        let Some(input) = session.inputs().iter().find(|i| i.name() == name) else {
            return Err(mismatch(
                format!("input {name}"),
                "present".into(),
                format!("inputs {input_names:?}"),
            ));
        };
        let (found_ty, found_dims) = tensor_of(input.dtype())
            .ok_or_else(|| mismatch(format!("input {name}"), "a tensor".into(), input.dtype().to_string()))?;
        let what = if name == INPUT_POINT_FEATURES {
            format!(" (metadata lidar2map.precision = {})", meta.precision.as_str())
        } else {
            String::new()
        };
        if found_ty != ty {
            return Err(mismatch(
                format!("input {name} element type{what}"),
                type_name(ty).into(),
                type_name(found_ty).into(),
            ));
        }
        // The point count must be dynamic; the feature width fixed.
        if found_dims.len() != 2 || found_dims[1] != dims[1] || found_dims[0] >= 0 {
            return Err(mismatch(format!("input {name} shape"), shape_text(&dims), shape_text(&found_dims)));
        }
    }

    let output_names: Vec<&str> = session.outputs().iter().map(|o| o.name()).collect();
    let Some(output) = session.outputs().iter().find(|o| o.name() == OUTPUT_LOGITS) else {
        return Err(mismatch(
            format!("output {OUTPUT_LOGITS}"),
            "present".into(),
            format!("outputs {output_names:?}"),
        ));
    };
    let (found_ty, found_dims) = tensor_of(output.dtype()).ok_or_else(|| {
        mismatch(format!("output {OUTPUT_LOGITS}"), "a tensor".into(), output.dtype().to_string())
    })?;
    if found_ty != float {
        return Err(mismatch(
            format!(
                "output {OUTPUT_LOGITS} element type (metadata lidar2map.precision = {})",
                meta.precision.as_str()
            ),
            type_name(float).into(),
            type_name(found_ty).into(),
        ));
    }
    let expected = expected_output_dims(meta);
    let field = format!(
        "output {OUTPUT_LOGITS} shape [1, classes, rows, cols] (classes from metadata lidar2map.classes, \
         rows x cols from metadata lidar2map.grid)"
    );
    if found_dims.len() != 4 {
        return Err(mismatch(field, shape_text(&expected), shape_text(&found_dims)));
    }
    let mut dynamic = false;
    for (e, f) in expected.iter().zip(&found_dims) {
        if *f < 0 {
            dynamic = true;
        } else if f != e {
            return Err(mismatch(field, shape_text(&expected), shape_text(&found_dims)));
        }
    }
    Ok(if dynamic { OutputShape::Dynamic } else { OutputShape::Checked })
}

/// `[1, classes, rows, cols]` for `meta`.
pub(crate) fn expected_output_dims(meta: &ModelMeta) -> [i64; 4] {
    [1, meta.classes.len() as i64, meta.grid.rows() as i64, meta.grid.cols() as i64]
}

/// The message of an output whose run-time shape differs from the metadata.
pub(crate) fn output_shape_mismatch(path: &Path, meta: &ModelMeta, found: &[i64]) -> Error {
    Error::ModelMismatch {
        path: path.to_path_buf(),
        field: format!(
            "output {OUTPUT_LOGITS} shape at run time (classes from metadata lidar2map.classes, rows x cols \
             from metadata lidar2map.grid)"
        ),
        expected: shape_text(&expected_output_dims(meta)),
        found: shape_text(found),
    }
}

fn tensor_of(ty: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    match ty {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.iter().copied().collect())),
        _ => None,
    }
}

/// `[?, 15]`: dynamic dimensions as `?`.
pub(crate) fn shape_text(dims: &[i64]) -> String {
    let parts: Vec<String> =
        dims.iter().map(|d| if *d < 0 { "?".to_string() } else { d.to_string() }).collect();
    format!("[{}]", parts.join(", "))
}

fn type_name(ty: TensorElementType) -> &'static str {
    match ty {
        TensorElementType::Float32 => "f32",
        TensorElementType::Float16 => "f16",
        TensorElementType::Float64 => "f64",
        TensorElementType::Bfloat16 => "bf16",
        TensorElementType::Int64 => "i64",
        TensorElementType::Int32 => "i32",
        TensorElementType::Int16 => "i16",
        TensorElementType::Int8 => "i8",
        TensorElementType::Uint8 => "u8",
        TensorElementType::Uint16 => "u16",
        TensorElementType::Uint32 => "u32",
        TensorElementType::Uint64 => "u64",
        TensorElementType::Bool => "bool",
        TensorElementType::String => "string",
        _ => "another element type",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_print_dynamic_dims_as_question_marks() {
        assert_eq!(shape_text(&[-1, 15]), "[?, 15]");
        assert_eq!(shape_text(&[1, 4, 200, 400]), "[1, 4, 200, 400]");
    }
}
