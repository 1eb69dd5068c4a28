//! `lidar2map train`: trains the student (with the camera teacher and distillation) on a
//! nuScenes-layout dataset or Argoverse 2 logs, or prints a model summary (`--summary`).

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Dataset;
use lidar2map_export::model::precision::Precision;
use lidar2map_export::train::bench::bench_steps;
use lidar2map_export::train::summary::summarize;
use lidar2map_export::train::{
    prepare_dataset, train, DatasetRecord, Distillation, RunOptions, TrainConfig, TrainDevices, TRAIN_PRESETS,
};

/// Arguments of `lidar2map train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// The dataset: a nuScenes root (tables in <DATA>/v1.0-*/), an Argoverse 2 log folder, or
    /// a folder of AV2 logs (<split>/<log_id>/); detected from the layout.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// nuScenes table folder name; by default the only `v1.0-*` folder in <DATA>.
    #[arg(long)]
    pub version: Option<String>,
    /// Training configuration JSON (as written beside every checkpoint).
    #[arg(long, conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Training preset: cpu_demo, cpu_small, paper_map, vehicle_setting_1 or vehicle_setting_2.
    #[arg(long)]
    pub preset: Option<String>,
    /// Distillation mode override: baseline, pgf2m_only, feature_kd, logit_kd or all.
    #[arg(long)]
    pub distillation: Option<String>,
    /// Camera count override for the teacher (0..=6).
    #[arg(long)]
    pub cameras: Option<usize>,
    /// BEV-FPD layer count override (1..=6).
    #[arg(long)]
    pub fpd_layers: Option<usize>,
    /// Distil from the teacher of an earlier run (its folder or a checkpoint folder), frozen,
    /// instead of training a teacher with the student (a controlled experiment, not the
    /// paper's online method). Needs a KD mode: feature_kd, logit_kd or all.
    #[arg(long, value_name = "RUN")]
    pub teacher_from: Option<PathBuf>,
    /// Run folder (config, losses.csv, loss.png, miou.png, metrics.json, checkpoints/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue from the newest checkpoint in <OUT>.
    #[arg(long)]
    pub resume: bool,
    /// Budget in steps (overrides the configuration).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Validate and checkpoint every this many steps (overrides the configuration).
    #[arg(long)]
    pub val_every: Option<usize>,
    /// Folder of the prepared-sample cache (default <OUT>/prepared).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Print parameters and MACs per module and exit.
    #[arg(long)]
    pub summary: bool,
    /// Backend and device to train on: flex (default), wgpu (wgpu's preferred adapter),
    /// wgpu:N (N-th discrete GPU), wgpu:cpu, cuda[:N] or rocm[:N]. The backends besides flex
    /// need the binary built with the cargo feature of the same name.
    #[arg(long, default_value = "flex")]
    pub device: String,
    /// Data-parallel training on several devices of one backend, comma-separated
    /// (`cuda:0,cuda:1`, `wgpu:0,wgpu:1`): each step's batch is split over them and their
    /// gradients summed on the first, so the effective batch stays the configuration's and the
    /// learning rate needs no change (a device may be named twice: gradient accumulation).
    #[arg(long, conflicts_with = "device", value_name = "LIST")]
    pub devices: Option<String>,
    /// Frames per step, the effective batch over all devices (overrides the configuration).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Time K training steps (after one warm-up step) on the prepared data and print samples
    /// per second split into data, forward, backward and optimiser; trains nothing to disk.
    #[arg(long, value_name = "K")]
    pub bench_steps: Option<usize>,
    /// The dtype the convolutions compute in: f32 (default), f16 (with dynamic loss scaling) or
    /// bf16; weights, batch norms, losses and the optimiser stay f32 (mixed precision).
    #[arg(long)]
    pub precision: Option<String>,
    /// Sweeps per frame, the keyframe's and earlier ones (overrides the configuration's
    /// `sweeps.sweeps`; written into the exported model's metadata, so the SDK accumulates as
    /// many).
    #[arg(long, value_name = "N")]
    pub sweeps: Option<u32>,
    /// Training keyframes carry 1 to N of their sweeps, drawn per keyframe; validation keeps
    /// all N (sets the configuration's `mixed_sweep_counts`).
    #[arg(long)]
    pub mixed_sweeps: bool,
}

/// The configuration the arguments name, with their overrides applied.
pub fn resolve_config(args: &TrainArgs) -> Result<TrainConfig> {
    let mut config = match (&args.config, &args.preset) {
        (Some(path), _) => TrainConfig::load_checked(path)?,
        (None, Some(name)) => TrainConfig::preset(name)?,
        (None, None) => {
            return Err(Error::InvalidArgument(format!(
                "train: pass --config FILE or --preset NAME ({})",
                TRAIN_PRESETS.join(", ")
            )))
        }
    };
    if let Some(mode) = &args.distillation {
        config.distillation = Distillation::parse(mode)?;
    }
    if let Some(n) = args.cameras {
        config.teacher.num_cameras = n;
    }
    if let Some(n) = args.fpd_layers {
        config.student.fpd_layers = n;
    }
    if let Some(n) = args.steps {
        config.steps = n;
        config.epochs = None;
    }
    if let Some(n) = args.val_every {
        config.val_every = n;
    }
    if let Some(n) = args.batch {
        config.batch_size = n;
    }
    if let Some(p) = &args.precision {
        config.precision = Precision::parse(p)?;
    }
    if let Some(n) = args.sweeps {
        config.sweeps.sweeps = n;
    }
    if args.mixed_sweeps {
        config.mixed_sweep_counts = true;
    }
    if let Some(run) = &args.teacher_from {
        config.frozen_teacher = Some(frozen_teacher_path(run)?);
    }
    config.validate()?;
    Ok(config)
}

/// `--teacher-from RUN` as an absolute path, so that the configuration saved in the run folder
/// names it from anywhere.
pub fn frozen_teacher_path(run: &std::path::Path) -> Result<String> {
    let path = run.canonicalize().map_err(|e| {
        Error::InvalidArgument(format!(
            "--teacher-from {}: no run folder there ({e}); name the folder of a run that trained a teacher",
            run.display()
        ))
    })?;
    Ok(path.to_string_lossy().into_owned())
}

fn print_summary(config: &TrainConfig) -> Result<()> {
    let rows = summarize(config)?;
    println!("{:<40} {:>14} {:>12}", "module", "parameters", "GMAC/frame");
    let (mut params, mut macs, mut student_params, mut student_macs) = (0, 0, 0, 0);
    for r in &rows {
        println!("{:<40} {:>14} {:>12.2}", r.module, r.params, r.macs as f64 / 1e9);
        params += r.params;
        macs += r.macs;
        if r.module.starts_with("student") {
            student_params += r.params;
            student_macs += r.macs;
        }
    }
    println!("{:<40} {:>14} {:>12.2}", "student (exported)", student_params, student_macs as f64 / 1e9);
    println!("{:<40} {:>14} {:>12.2}", "total (training)", params, macs as f64 / 1e9);
    println!(
        "grid {} x {} at {} m, {} FPD layers, {} cameras, distillation {}; point encoder MACs for {} points",
        config.student.grid.rows(),
        config.student.grid.cols(),
        config.student.grid.resolution_m,
        config.student.fpd_layers,
        config.teacher.num_cameras,
        config.distillation.name(),
        config.sweeps.max_points
    );
    Ok(())
}

/// Runs `lidar2map train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    let config = resolve_config(args)?;
    if args.summary {
        return print_summary(&config);
    }
    let (Some(data), Some(out)) = (&args.data, &args.out) else {
        return Err(Error::InvalidArgument(
            "train: --data DIR and --out RUN_DIR are required (or --summary)".into(),
        ));
    };
    let devices = TrainDevices::from_flags(&args.device, args.devices.as_deref())?;
    let replicas = devices.open()?;
    replicas.shards(config.batch_size)?;
    let mut dataset = Dataset::open(data, args.version.as_deref())?;
    let cache = args.cache.clone().unwrap_or_else(|| out.join("prepared"));
    let start = Instant::now();
    let set = prepare_dataset(&mut dataset, &config, &cache)?;
    DatasetRecord::of(&dataset, &cache).write(out)?;
    println!(
        "prepared {} training and {} validation frames of {} in {:.1} s (cache {})",
        set.train.len(),
        set.val.len(),
        dataset.describe(),
        start.elapsed().as_secs_f64(),
        cache.display()
    );
    if let Some(steps) = args.bench_steps {
        let report = bench_steps(&config, &set, &devices, steps)?;
        println!("{}", report.table());
        return Ok(());
    }
    let start = Instant::now();
    let options = RunOptions {
        run_dir: out.clone(),
        resume: args.resume,
        steps: args.steps,
        stop_after: None,
        progress: true,
        devices: devices.clone(),
    };
    let outcome = train(&config, &set, &options)?;
    let last = outcome.state.validations.last();
    println!(
        "trained {} steps on {devices} in {:.1} s; validation mIoU {}; checkpoint {}",
        outcome.state.step,
        start.elapsed().as_secs_f64(),
        last.map(|v| format!("{:.1} % ({:?})", 100.0 * v.report.miou, v.report.iou))
            .unwrap_or_else(|| "n/a (no validation scene)".into()),
        outcome.checkpoint.display()
    );
    if outcome.config.precision.scales_loss() {
        let scale = &outcome.model.loss_scale;
        println!(
            "precision {}: {} steps skipped on overflowing gradients, loss scale now {}",
            outcome.config.precision.name(),
            scale.skipped_steps(),
            scale.factor()
        );
    }
    Ok(())
}
