//! `lidar2map export`: writes `student.fp32.onnx`, `student.fp16.onnx` and
//! `student.config.json` for a preset or a saved configuration.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::{Error, Result};
use lidar2map_export::model::params::trainable_params;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::{export_with_config, untrained_student};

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
    #[arg(long)]
    pub untrained: bool,
    /// Seed of the untrained weights.
    #[arg(long, default_value_t = 666)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs the export.
pub fn run(args: &ExportArgs) -> Result<()> {
    if !args.untrained {
        return Err(Error::InvalidArgument(
            "export: only --untrained is available until training checkpoints exist (pass --untrained)"
                .into(),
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
