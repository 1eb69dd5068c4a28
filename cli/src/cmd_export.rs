//! `lidar2map export`: writes `student.fp32.onnx`, `student.fp16.onnx` and
//! `student.config.json` for a preset or a saved configuration, and with `--int8`
//! `student.int8.onnx`, calibrated on a run's training frames or on `--calibration DATA`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::engine::Engine;
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Layout;
use lidar2map_export::model::params::trainable_params;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::compare::compare_engines;
use lidar2map_export::onnx::int8::{Int8Options, RangeMethod};
use lidar2map_export::onnx::{
    calibration_frames, export_int8, export_student, export_with_config, meta_for, untrained_student,
    write_atomic, ExportedModels, CONFIG_FILE, DEFAULT_CALIBRATION_FRAMES,
};
use lidar2map_export::train::checkpoint::load_student;
use lidar2map_export::train::{prepare_dataset, DatasetRecord, TrainConfig};

/// Arguments of `lidar2map export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Student preset, the names `train --preset` takes: cpu_demo (alias edge), cpu_small,
    /// paper_map (alias map_setting), vehicle_setting_1 or vehicle_setting_2.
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
    /// Also write `student.int8.onnx` (QDQ: int8 weights per channel, uint8 activations),
    /// calibrated in ONNX Runtime on the run's training frames (or `--calibration`).
    #[arg(long)]
    pub int8: bool,
    /// Calibrate on the training frames of this dataset (nuScenes layout) instead of the
    /// run's own; required for `--untrained --int8`.
    #[arg(long, requires = "int8")]
    pub calibration: Option<PathBuf>,
    /// Calibration frames at most, spread evenly over the training frames.
    #[arg(long, default_value_t = DEFAULT_CALIBRATION_FRAMES, requires = "int8")]
    pub calibration_frames: usize,
    /// Activation range method: minmax, percentile (99.99) or percentile-<p>.
    #[arg(long, default_value = "percentile-99.99", requires = "int8")]
    pub calibration_method: String,
    /// Keep the first BEV convolution (on the pillar map) in float32.
    #[arg(long, requires = "int8")]
    pub keep_first_conv: bool,
    /// Quantize the head's last convolution (the logits) too; by default it stays float32.
    #[arg(long, requires = "int8")]
    pub quantize_last_conv: bool,
    /// Quantize each Concat's inputs with their own ranges (requantized when concatenated)
    /// instead of one shared range.
    #[arg(long, requires = "int8")]
    pub concat_own_ranges: bool,
}

/// What `--int8` asks for.
#[derive(Clone, Debug)]
pub struct Int8Request {
    /// A dataset to calibrate on instead of the run's own.
    pub calibration: Option<PathBuf>,
    /// Calibration frames at most.
    pub frames: usize,
    /// What to quantize and how.
    pub options: Int8Options,
}

impl Int8Request {
    /// The dataset to calibrate on: `--calibration` (its prepared frames cached in the run's
    /// `prepared/`, or `out_dir/prepared` without a run), else the one `run_dir` records
    /// (`dataset.json`, written by `lidar2map train`). Resolved before anything is exported.
    pub fn calibration_data(
        &self,
        run_dir: Option<&std::path::Path>,
        out_dir: &std::path::Path,
    ) -> Result<DatasetRecord> {
        match (&self.calibration, run_dir) {
            (Some(data), _) => Ok(DatasetRecord {
                data: data.clone(),
                version: match Layout::detect(data, None)? {
                    Layout::NuScenes { version } => version,
                    Layout::Av2 { .. } => String::new(),
                },
                cache: run_dir.map_or_else(|| out_dir.join("prepared"), |r| r.join("prepared")),
            }),
            (None, Some(run)) => DatasetRecord::read(run).map_err(|e| {
                Error::InvalidArgument(format!(
                    "export --int8: the run {} does not say what it was trained on ({e}); pass --calibration DATA",
                    run.display()
                ))
            }),
            (None, None) => Err(Error::InvalidArgument(
                "export --untrained --int8: pass --calibration DATA (an untrained export has no training frames)"
                    .into(),
            )),
        }
    }

    /// The request of `args`, `None` without `--int8`.
    pub fn of(args: &ExportArgs) -> Result<Option<Int8Request>> {
        if !args.int8 {
            return Ok(None);
        }
        if args.calibration_frames == 0 {
            return Err(Error::InvalidArgument(
                "export --calibration-frames: expected at least 1, found 0".into(),
            ));
        }
        Ok(Some(Int8Request {
            calibration: args.calibration.clone(),
            frames: args.calibration_frames,
            options: Int8Options {
                method: RangeMethod::parse(&args.calibration_method)?,
                keep_first_conv: args.keep_first_conv,
                keep_last_conv: !args.quantize_last_conv,
                concat_shares_range: !args.concat_own_ranges,
                threads: None,
                progress: true,
            },
        }))
    }
}

/// Runs the export.
pub fn run(args: &ExportArgs) -> Result<()> {
    let int8 = Int8Request::of(args)?;
    if let Some(run_dir) = &args.run {
        let record = int8.as_ref().map(|r| r.calibration_data(Some(run_dir), &args.out)).transpose()?;
        let (exported, train_config) = export_run(run_dir, &args.out)?;
        if let (Some(request), Some(record)) = (&int8, &record) {
            write_int8(&exported, &train_config, record, request)?;
        }
        return Ok(());
    }
    if !args.untrained {
        return Err(Error::InvalidArgument(
            "export: pass --run RUN_DIR (a trained checkpoint) or --untrained".into(),
        ));
    }
    let record = int8.as_ref().map(|r| r.calibration_data(None, &args.out)).transpose()?;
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
    if let (Some(request), Some(record)) = (&int8, &record) {
        // No teacher: the calibration frames need no camera images.
        let train_config = TrainConfig::around(config, TrainConfig::cpu_demo().teacher.camera, 0);
        write_int8(&out, &train_config, record, request)?;
    }
    Ok(())
}

/// Calibrates and writes `student.int8.onnx` beside `exported.fp32`, on the training frames
/// of `record` (see [`Int8Request::calibration_data`]).
pub fn write_int8(
    exported: &ExportedModels,
    train_config: &TrainConfig,
    record: &DatasetRecord,
    request: &Int8Request,
) -> Result<PathBuf> {
    let out_dir = exported.fp32.parent().unwrap_or(std::path::Path::new("."));
    let start = Instant::now();
    let mut dataset = record.open()?;
    let set = prepare_dataset(&mut dataset, train_config, &record.cache)?;
    let frames = calibration_frames(&set.train, request.frames);
    let source = match dataset.version() {
        Some(version) => format!("{} ({version}, training frames)", record.data.display()),
        None => format!("{} ({}, training frames)", record.data.display(), dataset.describe()),
    };
    let (path, report) = export_int8(&exported.fp32, &frames, &source, &request.options, out_dir)?;
    println!(
        "  {} ({} bytes): {} of {} convolutions int8, {} activations uint8, {} batch norms folded; \
         calibrated on {} frames ({}) in {:.1} s",
        path.display(),
        std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0),
        report.quantized_convs,
        report.quantized_convs + report.float_convs,
        report.quantized_tensors,
        report.folded_batch_norms,
        report.frames,
        request.options.method.name(),
        start.elapsed().as_secs_f64()
    );
    let (judged, which) =
        if set.val.is_empty() { (&set.train, "training") } else { (&set.val, "validation") };
    let fp32 = Engine::builder(&exported.fp32).commit()?;
    for (name, candidate) in [("INT8", &path), ("FP16", &exported.fp16)] {
        let c = compare_engines(&fp32, &Engine::builder(candidate).commit()?, judged)?;
        println!(
            "  {name} vs FP32 on {} {which} frames: label agreement {:.2} %, mIoU {:.1} % vs {:.1} % ({:+.1} points)",
            c.frames,
            100.0 * c.label_agreement,
            100.0 * c.candidate.miou,
            100.0 * c.reference.miou,
            100.0 * (c.candidate.miou - c.reference.miou)
        );
    }
    Ok(path)
}

/// Exports the student of a run's newest checkpoint, with the training configuration in the
/// metadata and the student configuration beside the models; returns the files and the
/// run's training configuration.
pub fn export_run(run_dir: &std::path::Path, out: &std::path::Path) -> Result<(ExportedModels, TrainConfig)> {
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
    Ok((exported, train_config))
}
