//! Checkpoints: `RUN_DIR/checkpoints/step-NNNNNN/` holds the model record (`model.bpk`), the
//! optimiser state (`optim.bpk`), the loop state (`state.json`) and the configuration
//! (`train.config.json`); `RUN_DIR/checkpoints/latest` names the newest.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::prelude::*;
use lidar2map::{Error, Result};
use serde::{Deserialize, Serialize};

use super::config::TrainConfig;
use super::step::TrainModel;
use super::validate::ValidationMetrics;

/// File name of the model record inside a checkpoint.
pub const MODEL_FILE: &str = "model.bpk";
/// File name of the optimiser state inside a checkpoint.
pub const OPTIM_FILE: &str = "optim.bpk";
/// File name of the loop state inside a checkpoint.
pub const STATE_FILE: &str = "state.json";
/// File name of the configuration (inside each checkpoint and at the run's top).
pub const CONFIG_FILE: &str = "train.config.json";

/// The loop state stored with a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LoopState {
    /// Optimiser steps done.
    pub step: usize,
    /// The budget.
    pub total_steps: usize,
    /// Validation results so far.
    pub validations: Vec<ValidationMetrics>,
}

/// The checkpoints folder of a run.
pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Writes a checkpoint of `model`, `optim` and `state`; returns its folder.
pub fn save_checkpoint(
    run_dir: &Path,
    config: &TrainConfig,
    model: &TrainModel,
    optim: &ModuleOptimizer,
    state: &LoopState,
) -> Result<PathBuf> {
    let root = checkpoints_dir(run_dir);
    let dir = root.join(format!("step-{:06}", state.step));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let model_path = dir.join(MODEL_FILE);
    model
        .clone()
        .save_file(&model_path)
        .map_err(|e| Error::format(&model_path, format!("saving the model record: {e:?}")))?;
    let optim_path = dir.join(OPTIM_FILE);
    optim
        .save(&optim_path)
        .map_err(|e| Error::format(&optim_path, format!("saving the optimiser state: {e:?}")))?;
    config.save_checked(&dir.join(CONFIG_FILE))?;
    let json =
        serde_json::to_string_pretty(state).map_err(|e| Error::Internal(format!("loop state JSON: {e}")))?;
    crate::onnx::write_atomic(&dir.join(STATE_FILE), json.as_bytes())?;
    let name = dir.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
    crate::onnx::write_atomic(&root.join("latest"), name.as_bytes())?;
    Ok(dir)
}

/// The newest checkpoint folder of a run, if any.
pub fn latest_checkpoint(run_dir: &Path) -> Result<Option<PathBuf>> {
    let latest = checkpoints_dir(run_dir).join("latest");
    if !latest.is_file() {
        return Ok(None);
    }
    let name = std::fs::read_to_string(&latest).map_err(|e| Error::io(&latest, e))?;
    let dir = checkpoints_dir(run_dir).join(name.trim());
    if !dir.join(STATE_FILE).is_file() {
        return Err(Error::format(
            &latest,
            format!("names checkpoint {} which has no {STATE_FILE}", dir.display()),
        ));
    }
    Ok(Some(dir))
}

/// The checkpoint folder `run_or_checkpoint` names: itself, or a run folder's newest.
pub fn resolve_checkpoint(run_or_checkpoint: &Path) -> Result<PathBuf> {
    if run_or_checkpoint.join(STATE_FILE).is_file() {
        return Ok(run_or_checkpoint.to_path_buf());
    }
    latest_checkpoint(run_or_checkpoint)?.ok_or_else(|| {
        Error::InvalidArgument(format!(
            "run {}: no checkpoint (checkpoints/latest missing)",
            run_or_checkpoint.display()
        ))
    })
}

/// A checkpoint read back.
pub struct Checkpoint {
    /// Its configuration.
    pub config: TrainConfig,
    /// The modules with the saved weights.
    pub model: TrainModel,
    /// The optimiser with the saved state.
    pub optim: ModuleOptimizer,
    /// The loop state.
    pub state: LoopState,
}

impl std::fmt::Debug for Checkpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Checkpoint")
            .field("config", &self.config)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

/// Reads the configuration of a checkpoint folder.
pub fn checkpoint_config(dir: &Path) -> Result<TrainConfig> {
    TrainConfig::load_checked(&dir.join(CONFIG_FILE))
}

/// Reads a checkpoint folder onto `device` (the model is rebuilt from the saved configuration,
/// then its record applied; parameter ids are restored so the optimiser state matches).
pub fn load_checkpoint(dir: &Path, device: &Device) -> Result<Checkpoint> {
    let config = checkpoint_config(dir)?;
    let state_path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&state_path).map_err(|e| Error::io(&state_path, e))?;
    let state: LoopState = serde_json::from_str(&text)
        .map_err(|e| Error::format(&state_path, format!("loop state JSON: {e}")))?;
    let model_path = dir.join(MODEL_FILE);
    let model = TrainModel::init(&config, device)?
        .try_load_file(&model_path)
        .map_err(|e| Error::format(&model_path, format!("model record: {e:?}")))?;
    let optim_path = dir.join(OPTIM_FILE);
    let optim = super::step::optimizer(&config)
        .load(&optim_path)
        .map_err(|e| Error::format(&optim_path, format!("optimiser state: {e:?}")))?;
    Ok(Checkpoint { config, model, optim, state })
}

/// The student of a run's newest checkpoint (or of a checkpoint folder) on the CPU, with its
/// configuration: what `lidar2map export --run` exports.
pub fn load_student(run_or_checkpoint: &Path) -> Result<(TrainConfig, crate::model::Student, String)> {
    let dir = resolve_checkpoint(run_or_checkpoint)?;
    let ckpt = load_checkpoint(&dir, &Device::flex())?;
    let id = format!("{}@step{}", dir.display(), ckpt.state.step);
    Ok((ckpt.config, ckpt.model.student, id))
}
