//! Untrained student models exported once per configuration and cached under the target
//! directory (`CARGO_TARGET_TMPDIR`), for the engine and frame benchmarks.

use std::path::{Path, PathBuf};

use lidar2map::Result;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::{export_untrained, ExportedModels, CONFIG_FILE, FP16_FILE, FP32_FILE};

/// Seed of the untrained weights (speed does not depend on it).
pub const SEED: u64 = 666;

/// The cache folder of the preset `name` below `root`.
pub fn cache_dir(root: &Path, name: &str) -> PathBuf {
    root.join("lidar2map-bench-models").join(name)
}

/// The FP32 and FP16 exports of `config` in `cache_dir(root, name)`, exported now unless
/// the folder already holds both files and the same config.
///
/// # Errors
/// Export or I/O errors.
pub fn exported(root: &Path, name: &str, config: &StudentConfig) -> Result<ExportedModels> {
    let dir = cache_dir(root, name);
    let models = ExportedModels { fp32: dir.join(FP32_FILE), fp16: dir.join(FP16_FILE) };
    let wanted = serde_json::to_string_pretty(config).unwrap_or_default();
    let cached = std::fs::read_to_string(dir.join(CONFIG_FILE)).map(|s| s == wanted).unwrap_or(false);
    if cached && models.fp32.exists() && models.fp16.exists() {
        return Ok(models);
    }
    export_untrained(config, SEED, &dir)
}
