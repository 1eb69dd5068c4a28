//! The student model's contract: ONNX input/output names and the `metadata_props` schema.
//!
//! Written by `lidar2map-export` into every exported file and checked by [`crate::engine`]
//! at load, so a model and the SDK cannot disagree about pre-processing.
//!
//! # Graph contract
//! | name | kind | type | shape |
//! |---|---|---|---|
//! | [`INPUT_POINT_FEATURES`] | input | f32 or f16 (per precision) | `[N, 15]`, N dynamic |
//! | [`INPUT_POINT_CELL_INDEX`] | input | i64 | `[N, 1]`, flat cell index `row * cols + col` |
//! | [`OUTPUT_LOGITS`] | output | f32 or f16 (per precision) | `[1, classes, rows, cols]` |
//!
//! Softmax is applied by the SDK (the exporter has no Softmax).

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::GridSpec;

/// Name of the per-point feature input.
pub const INPUT_POINT_FEATURES: &str = "point_features";
/// Name of the per-point cell index input.
pub const INPUT_POINT_CELL_INDEX: &str = "point_cell_index";
/// Name of the logits output.
pub const OUTPUT_LOGITS: &str = "logits";

/// Version of this metadata schema.
pub const FORMAT_VERSION: u32 = 1;

/// Metadata key prefix.
pub const KEY_PREFIX: &str = "lidar2map.";

/// The 15 per-point features, in column order (see [`crate::pillars`]).
pub const POINT_FEATURES: [&str; 15] = [
    "x_m",
    "y_m",
    "z_m",
    "intensity",
    "time_lag_s",
    "pillar_point_count",
    "dx_from_pillar_centroid_m",
    "dy_from_pillar_centroid_m",
    "dz_from_pillar_centroid_m",
    "pillar_centroid_x_m",
    "pillar_centroid_y_m",
    "pillar_centroid_z_m",
    "dx_from_cell_centre_m",
    "dy_from_cell_centre_m",
    "dz_from_cell_centre_m",
];

/// Numeric precision of a model's float inputs, outputs and weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit floats.
    Fp32,
    /// 16-bit floats (`half::f16`).
    Fp16,
}

impl Precision {
    /// `"fp32"` or `"fp16"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Fp16 => "fp16",
        }
    }
}

/// Multi-sweep accumulation parameters the model was trained with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// Number of sweeps (the keyframe plus `sweeps - 1` earlier ones).
    pub sweeps: u32,
    /// Points nearer than this to the sensor are skipped, metres.
    pub min_distance_m: f32,
    /// Points are trimmed to this many (current sweep first).
    pub max_points: u32,
}

impl SweepSpec {
    /// The reference configuration: 3 sweeps, 2.2 m, 81,920 points.
    pub const REFERENCE: SweepSpec = SweepSpec { sweeps: 3, min_distance_m: 2.2, max_points: 81_920 };
}

/// Everything a student model carries about its pre-processing, stored in `metadata_props`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// Schema version ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// The BEV grid of the output.
    pub grid: GridSpec,
    /// Class names, index 0 first (background).
    pub classes: Vec<String>,
    /// Point feature names in column order; must equal [`POINT_FEATURES`].
    pub point_features: Vec<String>,
    /// Sweep accumulation.
    pub sweeps: SweepSpec,
    /// Precision of the float tensors.
    pub precision: Precision,
    /// The training configuration, as JSON (opaque to the SDK).
    pub train_config: String,
    /// Identity of the checkpoint the model was exported from (e.g. a hash and step).
    pub checkpoint: String,
}

impl ModelMeta {
    /// Key/value pairs for ONNX `metadata_props`.
    pub fn to_props(&self) -> Vec<(String, String)> {
        let json = |v: &dyn erased::Json| v.to_json();
        vec![
            (key("format_version"), self.format_version.to_string()),
            (key("grid"), json(&self.grid)),
            (key("classes"), json(&self.classes)),
            (key("point_features"), json(&self.point_features)),
            (key("sweeps"), json(&self.sweeps)),
            (key("precision"), self.precision.as_str().to_string()),
            (key("train_config"), self.train_config.clone()),
            (key("checkpoint"), self.checkpoint.clone()),
        ]
    }

    /// Parses and checks `metadata_props` read from `path`.
    ///
    /// Errors name the missing or malformed key, and a value that differs from what this SDK
    /// supports (format version, point features) with expected and found.
    pub fn from_props(path: &Path, props: &HashMap<String, String>) -> Result<Self> {
        let get = |name: &str| -> Result<&String> {
            props.get(&key(name)).ok_or_else(|| Error::ModelMismatch {
                path: path.to_path_buf(),
                field: format!("metadata {}", key(name)),
                expected: "present".into(),
                found: "missing (not a lidar2map model, or exported without metadata)".into(),
            })
        };
        let parse = |name: &str, what: &str| -> Error {
            Error::ModelMismatch {
                path: path.to_path_buf(),
                field: format!("metadata {}", key(name)),
                expected: what.into(),
                found: props.get(&key(name)).cloned().unwrap_or_default(),
            }
        };
        let format_version: u32 =
            get("format_version")?.parse().map_err(|_| parse("format_version", "an integer"))?;
        if format_version != FORMAT_VERSION {
            return Err(Error::ModelMismatch {
                path: path.to_path_buf(),
                field: format!("metadata {}", key("format_version")),
                expected: FORMAT_VERSION.to_string(),
                found: format_version.to_string(),
            });
        }
        let grid: GridSpec =
            serde_json::from_str(get("grid")?).map_err(|_| parse("grid", "a GridSpec JSON object"))?;
        grid.validate().map_err(|e| parse("grid", &format!("a valid grid ({e})")))?;
        let classes: Vec<String> =
            serde_json::from_str(get("classes")?).map_err(|_| parse("classes", "a JSON array of names"))?;
        if classes.len() < 2 {
            return Err(parse("classes", "at least 2 class names"));
        }
        let point_features: Vec<String> = serde_json::from_str(get("point_features")?)
            .map_err(|_| parse("point_features", "a JSON array of names"))?;
        if point_features != POINT_FEATURES {
            return Err(Error::ModelMismatch {
                path: path.to_path_buf(),
                field: format!("metadata {}", key("point_features")),
                expected: format!("{POINT_FEATURES:?}"),
                found: format!("{point_features:?}"),
            });
        }
        let sweeps: SweepSpec =
            serde_json::from_str(get("sweeps")?).map_err(|_| parse("sweeps", "a SweepSpec JSON object"))?;
        if sweeps.sweeps == 0 || sweeps.max_points == 0 || !sweeps.min_distance_m.is_finite() {
            return Err(parse("sweeps", "sweeps >= 1, max_points >= 1, finite min_distance_m"));
        }
        let precision = match get("precision")?.as_str() {
            "fp32" => Precision::Fp32,
            "fp16" => Precision::Fp16,
            _ => return Err(parse("precision", "fp32 or fp16")),
        };
        Ok(ModelMeta {
            format_version,
            grid,
            classes,
            point_features,
            sweeps,
            precision,
            train_config: get("train_config")?.clone(),
            checkpoint: get("checkpoint")?.clone(),
        })
    }
}

fn key(name: &str) -> String {
    format!("{KEY_PREFIX}{name}")
}

mod erased {
    pub trait Json {
        fn to_json(&self) -> String;
    }
    impl<T: serde::Serialize> Json for T {
        fn to_json(&self) -> String {
            // Serialising plain data structs to JSON cannot fail.
            serde_json::to_string(self).unwrap_or_default()
        }
    }
}

/// The map-setting class names of the reference.
pub fn map_classes() -> Vec<String> {
    ["background", "divider", "ped_crossing", "boundary"].iter().map(|s| s.to_string()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta() -> ModelMeta {
        ModelMeta {
            format_version: FORMAT_VERSION,
            grid: GridSpec::MAP_SETTING,
            classes: map_classes(),
            point_features: POINT_FEATURES.iter().map(|s| s.to_string()).collect(),
            sweeps: SweepSpec::REFERENCE,
            precision: Precision::Fp16,
            train_config: "{}".into(),
            checkpoint: "test".into(),
        }
    }

    #[test]
    fn props_round_trip() {
        let m = meta();
        let props: HashMap<_, _> = m.to_props().into_iter().collect();
        assert_eq!(ModelMeta::from_props(Path::new("m.onnx"), &props).unwrap(), m);
    }

    #[test]
    fn missing_and_edited_keys_are_named() {
        let m = meta();
        let mut props: HashMap<_, _> = m.to_props().into_iter().collect();
        props.remove("lidar2map.grid");
        let e = ModelMeta::from_props(Path::new("m.onnx"), &props).unwrap_err().to_string();
        assert!(e.contains("lidar2map.grid") && e.contains("missing"), "{e}");
        let mut props: HashMap<_, _> = m.to_props().into_iter().collect();
        props.insert("lidar2map.format_version".into(), "7".into());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &props).unwrap_err().to_string();
        assert!(e.contains("expected 1, found 7"), "{e}");
    }
}
