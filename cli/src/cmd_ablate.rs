//! `lidar2map ablate`: equal-budget runs of the distillation modes (the paper's Tab. 6) and of
//! 2 / 4 / 6 BEV-FPD layers (Tab. 7) over several seeds, written as `ablation.md`,
//! `ablation.json` and `ablation.png` (see `lidar2map_export::train::ablation`).

use std::path::PathBuf;

use clap::Args;
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Dataset;
use lidar2map_export::train::ablation::{run_ablation, AblationPlan, Variant};
use lidar2map_export::train::{TrainConfig, TrainDevices};

/// Arguments of `lidar2map ablate`.
#[derive(Debug, Args)]
pub struct AblateArgs {
    /// The dataset: a nuScenes root or Argoverse 2 logs (see `lidar2map train --data`).
    #[arg(long)]
    pub data: PathBuf,
    /// nuScenes table folder name; by default the only `v1.0-*` folder in <DATA>.
    #[arg(long)]
    pub version: Option<String>,
    /// Base preset (default cpu_demo).
    #[arg(long, default_value = "cpu_demo")]
    pub preset: String,
    /// Base configuration JSON instead of a preset (as `lidar2map train --config`), e.g. a
    /// teacher with more cameras at a higher resolution; the rows override its distillation
    /// mode, FPD depth, steps and seed only.
    #[arg(long, conflicts_with = "preset", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Output folder: one run folder per variant and seed, `ablation.md`, `ablation.json` and
    /// `ablation.png`. Finished runs found there are read back, not trained again.
    #[arg(long)]
    pub out: PathBuf,
    /// Steps per run, the same for every row (equal student updates).
    #[arg(long)]
    pub steps: usize,
    /// Seeds per row: the preset's seed and the next K - 1.
    #[arg(long, default_value_t = 3, value_name = "K")]
    pub seeds: usize,
    /// Rows, comma-separated: a distillation mode (baseline, pgf2m_only, feature_kd, logit_kd,
    /// all) at the preset's FPD depth, or `mode:layers` (all:6). Default: every mode, then all
    /// at 2, 4 and 6 layers.
    #[arg(long, value_name = "LIST")]
    pub variants: Option<String>,
    /// Camera count override for the teacher (0..=6).
    #[arg(long)]
    pub cameras: Option<usize>,
    /// The distillation rows (feature_kd, logit_kd, all) distil from the teacher of this
    /// earlier run, frozen (see `lidar2map train --teacher-from`); the other rows are as
    /// without it.
    #[arg(long, value_name = "RUN")]
    pub teacher_from: Option<PathBuf>,
    /// Backend and device to train on: flex, wgpu[:N|:cpu], cuda[:N] or rocm[:N].
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Data-parallel training on several devices of one backend (see `lidar2map train
    /// --devices`).
    #[arg(long, conflicts_with = "device", value_name = "LIST")]
    pub devices: Option<String>,
}

/// Runs the ablation.
pub fn run(args: &AblateArgs) -> Result<()> {
    if args.steps == 0 || args.seeds == 0 {
        return Err(Error::InvalidArgument(format!(
            "ablate: --steps and --seeds must be >= 1, found {} and {}",
            args.steps, args.seeds
        )));
    }
    let devices = TrainDevices::from_flags(&args.device, args.devices.as_deref())?;
    let (mut base, base_name) = match &args.config {
        Some(path) => (TrainConfig::load_checked(path)?, path.display().to_string()),
        None => (TrainConfig::preset(&args.preset)?, args.preset.clone()),
    };
    if let Some(n) = args.cameras {
        base.teacher.num_cameras = n;
    }
    base.validate()?;
    devices.open()?.shards(base.batch_size)?;
    let variants = Variant::list(args.variants.as_deref(), base.student.fpd_layers)?;
    let mut dataset = Dataset::open(&args.data, args.version.as_deref())?;
    let plan = AblationPlan {
        base,
        preset: base_name,
        variants,
        seeds: args.seeds,
        steps: args.steps,
        out: args.out.clone(),
        devices,
        progress: true,
        frozen_teacher: args
            .teacher_from
            .as_deref()
            .map(crate::cmd_train::frozen_teacher_path)
            .transpose()?,
    };
    let report = run_ablation(&plan, &mut dataset)?;
    print!("{}", report.markdown());
    println!("wrote {}/ablation.md, ablation.json and ablation.png", args.out.display());
    Ok(())
}
