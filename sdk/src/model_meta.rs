//! The student model's contract: ONNX input/output names and the `metadata_props` schema.
//!
//! Written by `lidar2map-export` into every exported file and checked by [`crate::engine`]
//! at load, so a model and the SDK cannot disagree about pre-processing.
//!
//! # Graph contract
//! | name | kind | type | shape |
//! |---|---|---|---|
//! | [`INPUT_POINT_FEATURES`] | input | f32 or f16 ([`Precision::io`]) | `[N, 15]`, N dynamic |
//! | [`INPUT_POINT_CELL_INDEX`] | input | i64 | `[N, 1]`, flat cell index `row * cols + col` |
//! | [`OUTPUT_LOGITS`] | output | f32 or f16 ([`Precision::io`]) | `[1, classes, rows, cols]` |
//!
//! Softmax is applied by the SDK (the exporter has no Softmax).
//!
//! An INT8 model ([`Precision::Int8`]) is a QDQ graph: f32 inputs and outputs, int8 weights
//! and uint8 activations between `QuantizeLinear` / `DequantizeLinear` pairs inside. Its
//! metadata adds [`Calibration`] (key `lidar2map.calibration`), the identity of the frames its
//! activation ranges were calibrated on.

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

/// Version of this metadata schema. Version 2 added [`IntensitySpec`] (`lidar2map.intensity`);
/// version 1 files still load, as [`IntensitySpec::format_1`]. Version 3 added the optional
/// [`IntensitySpec::ground_level`] (an SDK of version 2 would ignore it and feed such a model
/// wrong intensities, so it refuses the file instead); version 2 files load without one.
pub const FORMAT_VERSION: u32 = 3;

/// The oldest metadata schema this SDK loads.
pub const OLDEST_FORMAT_VERSION: u32 = 1;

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
    /// int8 weights and uint8 activations in a QDQ graph; f32 inputs and outputs.
    Int8,
}

impl Precision {
    /// Every precision, in the order files are listed (`student.<precision>.onnx`).
    pub const ALL: [Precision; 3] = [Precision::Fp32, Precision::Fp16, Precision::Int8];

    /// `"fp32"`, `"fp16"` or `"int8"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Fp16 => "fp16",
            Precision::Int8 => "int8",
        }
    }

    /// The precision named `name` (as [`Precision::as_str`] writes it).
    pub fn parse(name: &str) -> Option<Precision> {
        Precision::ALL.into_iter().find(|p| p.as_str() == name)
    }

    /// The element type of the model's float inputs and outputs: [`Precision::Fp16`] for an
    /// FP16 model, [`Precision::Fp32`] for FP32 and INT8 models (a QDQ graph quantizes inside).
    pub fn io(self) -> Precision {
        match self {
            Precision::Fp16 => Precision::Fp16,
            Precision::Fp32 | Precision::Int8 => Precision::Fp32,
        }
    }
}

/// Where an INT8 model's activation ranges come from: stored as JSON in
/// `lidar2map.calibration`, required when the precision is `int8`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Calibration {
    /// The range method, e.g. `minmax` or `percentile-99.99`.
    pub method: String,
    /// Number of calibration frames.
    pub frames: u32,
    /// Where the frames came from (a dataset folder, a training run).
    pub source: String,
    /// A digest of the calibration inputs (hex FNV-1a over the frames' features and cells).
    pub digest: String,
}

/// How a model's `intensity` point feature relates to the points it is given (key
/// `lidar2map.intensity`, JSON `{"points": "reflectivity_0_1", "feature_scale": 255.0}`, and
/// `"ground_level": 0.047` from format version 3 when the model has one).
///
/// The SDK's readers give every point's intensity as reflectivity on 0..1
/// ([`crate::points::intensity`]); the feature is that times `feature_scale` (divided first by
/// the frame's ground level when `ground_level` is set), applied by
/// [`crate::points::intensity::for_model`] in training and in the engine alike. The
/// scale is a training choice: 255 keeps the feature on the range of the coordinates (a
/// 0..1 feature beside metres learns far more slowly at the demo's budgets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntensitySpec {
    /// The convention of the points' intensity: always
    /// [`crate::points::intensity::INTENSITY_CONVENTION`] (`reflectivity_0_1`).
    pub points: String,
    /// The factor from the points' intensity to the feature (finite, greater than 0).
    pub feature_scale: f32,
    /// The reflectivity (0..1) each frame's ground returns are brought to before the scale
    /// ([`crate::points::intensity::ground_median`]); `None`: the intensity as read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground_level: Option<f32>,
}

impl IntensitySpec {
    /// Reflectivity 0..1 scaled by `feature_scale`.
    pub fn reflectivity(feature_scale: f32) -> Self {
        IntensitySpec {
            points: crate::points::intensity::INTENSITY_CONVENTION.into(),
            feature_scale,
            ground_level: None,
        }
    }

    /// The same with each frame's ground returns brought to `ground_level` (0..1).
    pub fn with_ground_level(mut self, ground_level: f32) -> Self {
        self.ground_level = Some(ground_level);
        self
    }

    /// What a model of format version 1 (no `lidar2map.intensity`) was trained on: nuScenes'
    /// stored 0..255 values, i.e. reflectivity x 255.
    pub fn format_1() -> Self {
        IntensitySpec::reflectivity(crate::points::intensity::FULL_SCALE_U8)
    }
}

/// Multi-sweep accumulation parameters the model was trained with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// Number of sweeps (the keyframe plus `sweeps - 1` earlier ones).
    pub sweeps: u32,
    /// Points nearer than this to the sensor are skipped, metres.
    pub min_distance_m: f32,
    /// The point budget: at most this many points inside the grid, current sweep first
    /// (applied by [`crate::points::budget::fit_to_budget`]).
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
    /// The intensity feature's convention and scale ([`IntensitySpec::format_1`] when
    /// `format_version` is 1).
    pub intensity: IntensitySpec,
    /// The training configuration, as JSON (opaque to the SDK).
    pub train_config: String,
    /// Identity of the checkpoint the model was exported from (e.g. a hash and step).
    pub checkpoint: String,
    /// The calibration of an INT8 model (`None` for FP32 and FP16).
    pub calibration: Option<Calibration>,
}

impl ModelMeta {
    /// Key/value pairs for ONNX `metadata_props`.
    pub fn to_props(&self) -> Vec<(String, String)> {
        let json = |v: &dyn erased::Json| v.to_json();
        let mut props = vec![
            (key("format_version"), self.format_version.to_string()),
            (key("grid"), json(&self.grid)),
            (key("classes"), json(&self.classes)),
            (key("point_features"), json(&self.point_features)),
            (key("sweeps"), json(&self.sweeps)),
            (key("precision"), self.precision.as_str().to_string()),
            (key("train_config"), self.train_config.clone()),
            (key("checkpoint"), self.checkpoint.clone()),
        ];
        if self.format_version >= 2 {
            props.push((key("intensity"), json(&self.intensity)));
        }
        if let Some(c) = &self.calibration {
            props.push((key("calibration"), json(c)));
        }
        props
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
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&format_version) {
            return Err(Error::ModelMismatch {
                path: path.to_path_buf(),
                field: format!("metadata {}", key("format_version")),
                expected: format!("{OLDEST_FORMAT_VERSION}..={FORMAT_VERSION}"),
                found: if format_version > FORMAT_VERSION {
                    format!("{format_version} (a newer lidar2map wrote it: update the SDK)")
                } else {
                    format_version.to_string()
                },
            });
        }
        let intensity = match (format_version, props.get(&key("intensity"))) {
            (1, None) => IntensitySpec::format_1(),
            (1, Some(_)) => {
                return Err(parse(
                    "intensity",
                    "absent in a format-version-1 file (the key came with version 2)",
                ))
            }
            (_, None) => {
                return Err(Error::ModelMismatch {
                    path: path.to_path_buf(),
                    field: format!("metadata {}", key("intensity")),
                    expected: "present from format version 2".into(),
                    found: "missing (re-export the model with `lidar2map export`)".into(),
                })
            }
            (_, Some(text)) => {
                let expected = format!(
                    "{{\"points\": \"{}\", \"feature_scale\": a number > 0{}}}",
                    crate::points::intensity::INTENSITY_CONVENTION,
                    if format_version >= 3 {
                        ", optionally \"ground_level\": a number in (0, 1]"
                    } else {
                        " (no ground_level before format version 3)"
                    }
                );
                let spec: IntensitySpec =
                    serde_json::from_str(text).map_err(|_| parse("intensity", &expected))?;
                let level_ok = match spec.ground_level {
                    None => true,
                    Some(level) => format_version >= 3 && level > 0.0 && level <= 1.0,
                };
                if spec.points != crate::points::intensity::INTENSITY_CONVENTION
                    || !(spec.feature_scale.is_finite() && spec.feature_scale > 0.0)
                    || !level_ok
                {
                    return Err(parse("intensity", &expected));
                }
                spec
            }
        };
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
        let precision =
            Precision::parse(get("precision")?).ok_or_else(|| parse("precision", "fp32, fp16 or int8"))?;
        let calibration = match (precision, props.get(&key("calibration"))) {
            (Precision::Int8, None) => {
                return Err(Error::ModelMismatch {
                    path: path.to_path_buf(),
                    field: format!("metadata {}", key("calibration")),
                    expected: "present for precision int8".into(),
                    found: "missing (re-export with `lidar2map export --int8`)".into(),
                })
            }
            (Precision::Int8, Some(text)) => {
                let c: Calibration = serde_json::from_str(text)
                    .map_err(|_| parse("calibration", "a JSON object {method, frames, source, digest}"))?;
                if c.frames == 0 || c.method.is_empty() {
                    return Err(parse("calibration", "at least 1 frame and a method"));
                }
                Some(c)
            }
            (_, Some(_)) => {
                return Err(parse(
                    "calibration",
                    &format!("absent for precision {} (only int8 models are calibrated)", precision.as_str()),
                ))
            }
            (_, None) => None,
        };
        Ok(ModelMeta {
            format_version,
            grid,
            classes,
            point_features,
            sweeps,
            precision,
            intensity,
            train_config: get("train_config")?.clone(),
            checkpoint: get("checkpoint")?.clone(),
            calibration,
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
            intensity: IntensitySpec::reflectivity(255.0),
            train_config: "{}".into(),
            checkpoint: "test".into(),
            calibration: None,
        }
    }

    fn int8_meta() -> ModelMeta {
        ModelMeta {
            precision: Precision::Int8,
            calibration: Some(Calibration {
                method: "percentile-99.99".into(),
                frames: 64,
                source: "run/prepared".into(),
                digest: "0123456789abcdef".into(),
            }),
            ..meta()
        }
    }

    #[test]
    fn int8_metadata_round_trips_and_needs_its_calibration() {
        let m = int8_meta();
        let props: HashMap<_, _> = m.to_props().into_iter().collect();
        assert_eq!(ModelMeta::from_props(Path::new("m.onnx"), &props).unwrap(), m);
        assert_eq!(m.precision.io(), Precision::Fp32);
        let mut missing = props.clone();
        missing.remove("lidar2map.calibration");
        let e = ModelMeta::from_props(Path::new("m.onnx"), &missing).unwrap_err().to_string();
        assert!(e.contains("lidar2map.calibration") && e.contains("--int8"), "{e}");
        let mut bad = props.clone();
        bad.insert("lidar2map.calibration".into(), "{\"method\": \"minmax\"}".into());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &bad).unwrap_err().to_string();
        assert!(e.contains("lidar2map.calibration") && e.contains("digest"), "{e}");
        let mut fp16: HashMap<_, _> = meta().to_props().into_iter().collect();
        fp16.insert("lidar2map.calibration".into(), props["lidar2map.calibration"].clone());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &fp16).unwrap_err().to_string();
        assert!(e.contains("only int8"), "{e}");
        let mut unknown = props;
        unknown.insert("lidar2map.precision".into(), "int4".into());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &unknown).unwrap_err().to_string();
        assert!(e.contains("fp32, fp16 or int8") && e.contains("int4"), "{e}");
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
        assert!(e.contains("expected 1..=3, found 7 (a newer lidar2map"), "{e}");
    }

    #[test]
    fn the_intensity_convention_is_required_from_version_2_and_implied_before() {
        let m = meta();
        let props: HashMap<_, _> = m.to_props().into_iter().collect();
        assert_eq!(props["lidar2map.intensity"], r#"{"points":"reflectivity_0_1","feature_scale":255.0}"#);
        let mut missing = props.clone();
        missing.remove("lidar2map.intensity");
        let e = ModelMeta::from_props(Path::new("m.onnx"), &missing).unwrap_err().to_string();
        assert!(e.contains("lidar2map.intensity") && e.contains("re-export"), "{e}");
        for bad in [
            "raw",
            r#"{"points":"raw_0_255","feature_scale":1.0}"#,
            r#"{"points":"reflectivity_0_1","feature_scale":0.0}"#,
        ] {
            let mut other = props.clone();
            other.insert("lidar2map.intensity".into(), bad.into());
            let e = ModelMeta::from_props(Path::new("m.onnx"), &other).unwrap_err().to_string();
            assert!(e.contains("reflectivity_0_1") && e.contains("feature_scale") && e.contains(bad), "{e}");
        }
        // A version-1 file: no key, read as trained on 0..255, written back the same.
        let mut v1 = missing;
        v1.insert("lidar2map.format_version".into(), "1".into());
        let legacy = ModelMeta::from_props(Path::new("m.onnx"), &v1).unwrap();
        assert_eq!(legacy.intensity, IntensitySpec::format_1());
        assert_eq!(legacy.intensity.feature_scale, 255.0);
        let round: HashMap<_, _> = legacy.to_props().into_iter().collect();
        assert_eq!(round, v1);
        let mut v1_with_key = v1;
        v1_with_key.insert("lidar2map.intensity".into(), props["lidar2map.intensity"].clone());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &v1_with_key).unwrap_err().to_string();
        assert!(e.contains("version-1"), "{e}");
    }

    #[test]
    fn a_ground_level_round_trips_from_version_3_and_is_refused_before() {
        let m =
            ModelMeta { intensity: IntensitySpec::reflectivity(255.0).with_ground_level(0.047), ..meta() };
        let props: HashMap<_, _> = m.to_props().into_iter().collect();
        let text = r#"{"points":"reflectivity_0_1","feature_scale":255.0,"ground_level":0.047}"#;
        assert_eq!(props["lidar2map.intensity"], text);
        assert_eq!(ModelMeta::from_props(Path::new("m.onnx"), &props).unwrap(), m);
        for bad in ["0.0", "1.5", "-0.1", "\"bright\""] {
            let mut other = props.clone();
            let value = text.replace("0.047", bad);
            other.insert("lidar2map.intensity".into(), value.clone());
            let e = ModelMeta::from_props(Path::new("m.onnx"), &other).unwrap_err().to_string();
            assert!(e.contains("ground_level") && e.contains("(0, 1]") && e.contains(&value), "{e}");
        }
        // A version-2 file: loads without a level, and may not carry one.
        let mut v2: HashMap<_, _> = meta().to_props().into_iter().collect();
        v2.insert("lidar2map.format_version".into(), "2".into());
        let loaded = ModelMeta::from_props(Path::new("m.onnx"), &v2).unwrap();
        assert_eq!(loaded.intensity, IntensitySpec::reflectivity(255.0));
        v2.insert("lidar2map.intensity".into(), text.into());
        let e = ModelMeta::from_props(Path::new("m.onnx"), &v2).unwrap_err().to_string();
        assert!(e.contains("no ground_level before format version 3"), "{e}");
    }
}
