//! ONNX export of the student: capture ([`capture`]), contract names, metadata and compact
//! constants ([`rewrite`]), float16 conversion ([`fp16`]), INT8 QDQ quantization calibrated in
//! ONNX Runtime ([`int8`]) and cross-checks with Python's `onnx` checker and ONNX Runtime
//! ([`verify`]).
//!
//! The files follow `lidar2map::model_meta`: inputs `point_features` `[N, 15]` and
//! `point_cell_index` `[N, 1]` (int64), output `logits` `[1, classes, rows, cols]`, no softmax.

pub mod capture;
pub mod compare;
pub mod flops;
pub mod fp16;
pub mod graph;
pub mod int8;
pub mod rewrite;
pub mod verify;

use std::path::{Path, PathBuf};

use lidar2map::model_meta::{Calibration, ModelMeta, Precision, SweepSpec, FORMAT_VERSION, POINT_FEATURES};
use lidar2map::{Error, Result};
use onnx_ir::{Message, ModelProto};

use crate::model::init::{fnv1a_extend, reinit_deterministic, FNV1A_OFFSET};
use crate::model::{Student, StudentConfig};
use crate::train::PreparedSample;
use int8::{CalibrationFrame, Int8Options, Int8Report};

/// File name of the float32 model.
pub const FP32_FILE: &str = "student.fp32.onnx";
/// File name of the float16 model.
pub const FP16_FILE: &str = "student.fp16.onnx";
/// Calibration frames an INT8 export takes by default (spread evenly over the training
/// frames; 256 measured no better, see the README).
pub const DEFAULT_CALIBRATION_FRAMES: usize = 64;
/// File name of the INT8 (QDQ) model.
pub const INT8_FILE: &str = "student.int8.onnx";
/// File name of the student configuration written beside the models.
pub const CONFIG_FILE: &str = "student.config.json";
/// Zero initializers at least this large become `ConstantOfShape` nodes.
pub const MIN_ZEROS_TO_CONSTANT: usize = 1024;

/// The files written by [`export_student`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportedModels {
    /// `student.fp32.onnx`.
    pub fp32: PathBuf,
    /// `student.fp16.onnx`.
    pub fp16: PathBuf,
}

/// Exports `model` as `student.fp32.onnx` and `student.fp16.onnx` into `out_dir` (created if
/// missing), each with `meta_base`'s metadata and its own precision. Files are written
/// atomically (temporary file, then rename). Same model and meta give identical bytes.
///
/// Errors when `meta_base` disagrees with the model's grid or class count, or on I/O.
pub fn export_student(model: &Student, meta_base: &ModelMeta, out_dir: &Path) -> Result<ExportedModels> {
    let (rows, cols) = model.grid_shape();
    if (meta_base.grid.rows(), meta_base.grid.cols()) != (rows, cols) {
        return Err(Error::InvalidArgument(format!(
            "export metadata grid: expected {rows} x {cols} cells (the model's), found {} x {}",
            meta_base.grid.rows(),
            meta_base.grid.cols()
        )));
    }
    let classes = model.fpd.classifier.weight.dims()[0];
    if meta_base.classes.len() != classes {
        return Err(Error::InvalidArgument(format!(
            "export metadata classes: expected {classes} names (the model's), found {}",
            meta_base.classes.len()
        )));
    }
    let mut proto = capture::capture_student(model)?;
    rewrite::set_contract_names(&mut proto)?;
    rewrite::canonicalize_names(&mut proto)?;
    rewrite::resize_full_rank(&mut proto)?;

    let mut fp16 = proto.clone();
    fp16::convert_to_fp16(&mut fp16)?;
    let mut fp32 = proto;
    for (m, precision) in [(&mut fp32, Precision::Fp32), (&mut fp16, Precision::Fp16)] {
        rewrite::zeros_to_constant_of_shape(m, MIN_ZEROS_TO_CONSTANT)?;
        rewrite::set_metadata(m, &ModelMeta { precision, ..meta_base.clone() });
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let out = ExportedModels { fp32: out_dir.join(FP32_FILE), fp16: out_dir.join(FP16_FILE) };
    write_atomic(&out.fp32, &encode(&fp32)?)?;
    write_atomic(&out.fp16, &encode(&fp16)?)?;
    Ok(out)
}

/// The metadata of an export of `config` (reference sweeps, the config as `train_config`).
pub fn meta_for(config: &StudentConfig, checkpoint: &str) -> ModelMeta {
    ModelMeta {
        format_version: FORMAT_VERSION,
        grid: config.grid,
        classes: config.classes.clone(),
        point_features: POINT_FEATURES.iter().map(|s| s.to_string()).collect(),
        sweeps: SweepSpec::REFERENCE,
        precision: Precision::Fp32,
        intensity: config.intensity_spec(),
        train_config: serde_json::to_string(config).unwrap_or_default(),
        checkpoint: checkpoint.to_string(),
        calibration: None,
    }
}

/// The untrained student of `config` with weights drawn deterministically from `seed`.
pub fn untrained_student(config: &StudentConfig, seed: u64) -> Result<Student> {
    let device = burn::prelude::Device::flex();
    Ok(reinit_deterministic(config.init(&device)?, seed))
}

/// Exports an untrained student (see [`untrained_student`]) with its config beside it
/// ([`CONFIG_FILE`]); the checkpoint is recorded as `untrained-seed<seed>`. Deterministic:
/// same config and seed give identical bytes.
pub fn export_untrained(config: &StudentConfig, seed: u64, out_dir: &Path) -> Result<ExportedModels> {
    let model = untrained_student(config, seed)?;
    export_with_config(&model, config, &format!("untrained-seed{seed}"), out_dir)
}

/// Exports `model` (built from `config`) with [`meta_for`]`(config, checkpoint)` and writes
/// the config beside the models as [`CONFIG_FILE`].
pub fn export_with_config(
    model: &Student,
    config: &StudentConfig,
    checkpoint: &str,
    out_dir: &Path,
) -> Result<ExportedModels> {
    let out = export_student(model, &meta_for(config, checkpoint), out_dir)?;
    let config_path = out_dir.join(CONFIG_FILE);
    write_atomic(&config_path, serde_json::to_string_pretty(config).unwrap_or_default().as_bytes())?;
    Ok(out)
}

/// Writes `student.int8.onnx` into `out_dir`: the FP32 model at `fp32_path` (an export of
/// this crate) quantized by [`int8::quantize_int8`] with `frames`, its metadata the FP32
/// file's with precision `int8` and the [`Calibration`] (`source` names where the frames
/// came from). Deterministic: same file, frames and options give identical bytes.
///
/// # Errors
/// [`Error::Io`], [`Error::Model`] for a file that is not an ONNX model,
/// [`Error::ModelMismatch`] for one whose metadata is not an FP32 student's, and the
/// quantizer's errors.
pub fn export_int8(
    fp32_path: &Path,
    frames: &[CalibrationFrame<'_>],
    source: &str,
    options: &Int8Options,
    out_dir: &Path,
) -> Result<(PathBuf, Int8Report)> {
    let bytes = std::fs::read(fp32_path).map_err(|e| Error::io(fp32_path, e))?;
    let proto = ModelProto::parse_from_bytes(&bytes).map_err(|e| Error::Model {
        path: fp32_path.to_path_buf(),
        what: format!("not an ONNX model: {e}"),
    })?;
    let props = proto.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect();
    let mut meta = ModelMeta::from_props(fp32_path, &props)?;
    if meta.precision != Precision::Fp32 {
        return Err(Error::ModelMismatch {
            path: fp32_path.to_path_buf(),
            field: "metadata lidar2map.precision (the model to quantize)".into(),
            expected: "fp32".into(),
            found: meta.precision.as_str().into(),
        });
    }
    let (mut quantized, report) = int8::quantize_int8(&proto, frames, options)?;
    meta.precision = Precision::Int8;
    meta.calibration = Some(Calibration {
        method: options.method.name(),
        frames: frames.len() as u32,
        source: source.to_string(),
        digest: calibration_digest(frames),
    });
    rewrite::set_metadata(&mut quantized, &meta);
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let path = out_dir.join(INT8_FILE);
    write_atomic(&path, &encode(&quantized)?)?;
    Ok((path, report))
}

/// Up to `max` calibration frames spread evenly over `samples` (all of them when fewer).
pub fn calibration_frames(samples: &[PreparedSample], max: usize) -> Vec<CalibrationFrame<'_>> {
    let take = samples.len().min(max);
    (0..take)
        .map(|i| &samples[i * samples.len() / take])
        .map(|s| CalibrationFrame { point_features: &s.point_features, cell_index: &s.cell_index })
        .collect()
}

/// Hex FNV-1a over the frames' features and cell indices, in order.
pub fn calibration_digest(frames: &[CalibrationFrame<'_>]) -> String {
    let mut hash = FNV1A_OFFSET;
    for f in frames {
        hash = f.point_features.iter().fold(hash, |h, v| fnv1a_extend(h, &v.to_le_bytes()));
        hash = f.cell_index.iter().fold(hash, |h, v| fnv1a_extend(h, &v.to_le_bytes()));
    }
    format!("{hash:016x}")
}

fn encode(model: &ModelProto) -> Result<Vec<u8>> {
    model.write_to_bytes().map_err(|e| Error::Internal(format!("serialising ONNX model: {e}")))
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::graph::{FLOAT, FLOAT16, INT64};
    use super::*;
    use lidar2map::model_meta::{INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS};

    fn read(path: &Path) -> ModelProto {
        ModelProto::parse_from_bytes(&std::fs::read(path).unwrap()).unwrap()
    }

    #[test]
    fn export_is_deterministic_and_follows_the_contract() {
        let config = StudentConfig::cpu_small();
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let first = export_untrained(&config, 11, a.path()).unwrap();
        let second = export_untrained(&config, 11, b.path()).unwrap();
        for (x, y) in [(&first.fp32, &second.fp32), (&first.fp16, &second.fp16)] {
            assert_eq!(std::fs::read(x).unwrap(), std::fs::read(y).unwrap(), "{} differs", x.display());
        }
        let other = export_untrained(&config, 12, b.path()).unwrap();
        assert_ne!(std::fs::read(&first.fp32).unwrap(), std::fs::read(&other.fp32).unwrap());
        assert_eq!(StudentConfig::load_checked(&a.path().join(CONFIG_FILE)).unwrap().fpd_layers, 3);

        for (path, float, precision) in [(&first.fp32, FLOAT, "fp32"), (&first.fp16, FLOAT16, "fp16")] {
            let model = read(path);
            let g = model.graph.as_ref().unwrap();
            let io: Vec<(&str, i32)> = g
                .input
                .iter()
                .chain(g.output.iter())
                .map(|v| (v.name.as_str(), v.type_.tensor_type().elem_type))
                .collect();
            assert_eq!(
                io,
                vec![(INPUT_POINT_FEATURES, float), (INPUT_POINT_CELL_INDEX, INT64), (OUTPUT_LOGITS, float)]
            );
            let props: std::collections::HashMap<_, _> =
                model.metadata_props.iter().map(|p| (p.key.clone(), p.value.clone())).collect();
            let meta = ModelMeta::from_props(path, &props).unwrap();
            assert_eq!(meta.precision.as_str(), precision);
            assert_eq!(meta.checkpoint, "untrained-seed11");
            // No large constant zero initializer is left; Resize is in the full-rank form.
            assert!(g.initializer.iter().all(
                |t| graph::element_count(t) < MIN_ZEROS_TO_CONSTANT || t.raw_data.iter().any(|&b| b != 0)
            ));
            assert!(g.node.iter().any(|n| n.op_type == "ConstantOfShape"));
            for n in g.node.iter().filter(|n| n.op_type == "Resize") {
                assert!(graph::attribute(n, "axes").is_none(), "{}", n.name);
            }
        }
    }

    #[test]
    fn fp16_keeps_the_scatter_mean_in_fp32() {
        let config = StudentConfig::cpu_small();
        let dir = tempfile::tempdir().unwrap();
        let out = export_untrained(&config, 1, dir.path()).unwrap();
        let model = read(&out.fp16);
        let g = model.graph.as_ref().unwrap();
        let types = graph::value_types(g).unwrap();
        let scatters: Vec<_> = g.node.iter().filter(|n| n.op_type == "ScatterElements").collect();
        assert_eq!(scatters.len(), 2);
        for n in &scatters {
            assert_eq!(types[&n.input[0]], FLOAT, "scatter data");
            assert_eq!(types[&n.input[2]], FLOAT, "scatter updates");
            assert_eq!(types[&n.output[0]], FLOAT);
        }
        let div = g.node.iter().find(|n| n.op_type == "Div").unwrap();
        assert_eq!(types[&div.output[0]], FLOAT, "the mean is computed in fp32");
        assert!(g.node.iter().filter(|n| n.op_type == "Conv").all(|n| types[&n.output[0]] == FLOAT16));
        let f32_weights: usize =
            g.initializer.iter().filter(|t| t.data_type == FLOAT).map(graph::element_count).sum();
        assert!(f32_weights < 16, "{f32_weights} float32 initializer elements remain");
        let fp32_size = std::fs::metadata(&out.fp32).unwrap().len();
        let fp16_size = std::fs::metadata(&out.fp16).unwrap().len();
        assert!(fp16_size * 10 < fp32_size * 6, "fp16 {fp16_size} B vs fp32 {fp32_size} B");
    }

    #[test]
    fn export_rejects_metadata_of_another_model() {
        let config = StudentConfig::cpu_small();
        let model = untrained_student(&config, 1).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut meta = meta_for(&StudentConfig::map_setting(), "x");
        let e = export_student(&model, &meta, dir.path()).unwrap_err().to_string();
        assert!(e.contains("grid") && e.contains("100 x 200"), "{e}");
        meta.grid = config.grid;
        meta.classes.pop();
        let e = export_student(&model, &meta, dir.path()).unwrap_err().to_string();
        assert!(e.contains("classes") && e.contains("found 3"), "{e}");
    }

    #[test]
    fn burn_onnx_importer_reads_the_export() {
        // burn-onnx's importer front end rejects the exporter's `Resize` `axes` form; the
        // full-rank rewrite makes both files importable (a ModelGen build of the FP32 file
        // was also compiled and matched ONNX Runtime, see the project notes).
        let dir = tempfile::tempdir().unwrap();
        let out = export_untrained(&StudentConfig::cpu_small(), 2, dir.path()).unwrap();
        for path in [&out.fp32, &out.fp16] {
            let graph = onnx_ir::OnnxGraphBuilder::new()
                .parse_file(path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let names: Vec<&str> = graph.inputs.iter().map(|i| i.name.as_str()).collect();
            assert_eq!(names, [INPUT_POINT_FEATURES, INPUT_POINT_CELL_INDEX]);
            assert_eq!(graph.outputs.len(), 1, "{}", path.display());
        }
    }
}
