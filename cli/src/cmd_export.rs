//! `lidar2map export`: writes `student.fp32.onnx`, `student.fp16.onnx` and
//! `student.config.json` for a preset or a saved configuration.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::{Error, Result};
use lidar2map_export::model::params::trainable_params;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::{
    export_student, export_with_config, meta_for, untrained_student, write_atomic, ExportedModels,
    CONFIG_FILE,
};
use lidar2map_export::train::checkpoint::load_student;

/// Arguments of `lidar2map export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Student preset: cpu_small, map_setting, vehicle_setting_1 or vehicle_setting_2.
    #[arg(long, default_value = "cpu_small", conflicts_with = "config")]
    pub preset: String,
    /// A student configuration JSON (as written beside every export) instead of a preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Export freshly initialised weights (no training checkpoint yet).
    #[arg(long, conflicts_with = "run")]
    pub untrained: bool,
    /// Export the student of a training run's newest checkpoint (a run folder of
    /// `lidar2map train`, or one checkpoint folder inside it).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Seed of the untrained weights.
    #[arg(long, default_value_t = 666)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the export.
pub fn run(args: &ExportArgs) -> Result<()> {
    if let Some(run_dir) = &args.run {
        return export_run(run_dir, &args.out).map(|_| ());
    }
    if !args.untrained {
        return Err(Error::InvalidArgument(
            "export: pass --run RUN_DIR (a trained checkpoint) or --untrained".into(),
        ));
    }
    let config = match &args.config {
        Some(path) => StudentConfig::load_checked(path)?,
        None => StudentConfig::preset(&args.preset)?,
    };
    let spinner = ProgressBar::new_spinner().with_style(
        ProgressStyle::with_template("{spinner} {msg} [{elapsed}]")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    spinner.enable_steady_tick(Duration::from_millis(200));
    spinner.set_message(format!(
        "exporting untrained student ({} x {} grid, {} FPD layers)",
        config.grid.rows(),
        config.grid.cols(),
        config.fpd_layers
    ));
    let start = Instant::now();
    let model = untrained_student(&config, args.seed)?;
    let params = trainable_params(&model);
    let out = export_with_config(&model, &config, &format!("untrained-seed{}", args.seed), &args.out)?;
    spinner.finish_and_clear();
    let size = |p: &PathBuf| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    println!(
        "exported {params} parameters in {:.1} s:\n  {} ({} bytes)\n  {} ({} bytes)",
        start.elapsed().as_secs_f64(),
        out.fp32.display(),
        size(&out.fp32),
        out.fp16.display(),
        size(&out.fp16)
    );
    Ok(())
}

/// Exports the student of a run's newest checkpoint, with the training configuration in the
/// metadata and the student configuration beside the models.
pub fn export_run(run_dir: &std::path::Path, out: &std::path::Path) -> Result<ExportedModels> {
    let start = Instant::now();
    let (train_config, student, checkpoint) = load_student(run_dir)?;
    let mut meta = meta_for(&train_config.student, &checkpoint);
    meta.sweeps = train_config.sweeps;
    meta.train_config = serde_json::to_string(&train_config)
        .map_err(|e| Error::Internal(format!("training config JSON: {e}")))?;
    let exported = export_student(&student, &meta, out)?;
    write_atomic(
        &out.join(CONFIG_FILE),
        serde_json::to_string_pretty(&train_config.student).unwrap_or_default().as_bytes(),
    )?;
    println!(
        "exported {} parameters from {checkpoint} in {:.1} s:\n  {}\n  {}",
        trainable_params(&student),
        start.elapsed().as_secs_f64(),
        exported.fp32.display(),
        exported.fp16.display()
    );
    Ok(exported)
}
