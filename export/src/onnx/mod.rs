//! ONNX export of the student: capture ([`capture`]), contract names, metadata and compact
//! constants ([`rewrite`]), float16 conversion ([`fp16`]) and cross-checks with Python's
//! `onnx` checker and ONNX Runtime ([`verify`]).
//!
//! The files follow `lidar2map::model_meta`: inputs `point_features` `[N, 15]` and
//! `point_cell_index` `[N, 1]` (int64), output `logits` `[1, classes, rows, cols]`, no softmax.

pub mod capture;
pub mod fp16;
pub mod graph;
pub mod rewrite;
pub mod verify;

use std::path::{Path, PathBuf};

use lidar2map::model_meta::{ModelMeta, Precision, SweepSpec, FORMAT_VERSION, POINT_FEATURES};
use lidar2map::{Error, Result};
use onnx_ir::{Message, ModelProto};

use crate::model::init::reinit_deterministic;
use crate::model::{Student, StudentConfig};

/// File name of the float32 model.
pub const FP32_FILE: &str = "student.fp32.onnx";
/// File name of the float16 model.
pub const FP16_FILE: &str = "student.fp16.onnx";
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
        train_config: serde_json::to_string(config).unwrap_or_default(),
        checkpoint: checkpoint.to_string(),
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
    let out = export_student(&model, &meta_for(config, &format!("untrained-seed{seed}")), out_dir)?;
    let config_path = out_dir.join(CONFIG_FILE);
    write_atomic(&config_path, serde_json::to_string_pretty(config).unwrap_or_default().as_bytes())?;
    Ok(out)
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
