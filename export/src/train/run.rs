//! The training loop: seeded frame order, steps with a progress bar, per-step loss CSV, loss
//! and mIoU plots, periodic validation and checkpoints, and resume.
//!
//! Files in the run folder: `train.config.json`, `losses.csv`, `loss.png`, `miou.png`,
//! `metrics.json` (every validation) and `checkpoints/`.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::{Error, Result};

use crate::model::init::SplitMix64;

use super::checkpoint::{latest_checkpoint, load_checkpoint, save_checkpoint, LoopState, CONFIG_FILE};
use super::config::TrainConfig;
use super::dataset::PreparedSet;
use super::loader::{LoadPlan, Prefetch, PREFETCH_STEPS};
use super::parallel::TrainDevices;
use super::plot::{smooth, write_plot, Series, PALETTE};
use super::step::{optimizer, StepLosses, TrainModel};
use super::validate::{evaluate, evaluate_teacher, ValidationMetrics};

/// How to run the loop.
#[derive(Clone, Debug, PartialEq)]
pub struct RunOptions {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Continue from the newest checkpoint in the run folder (its configuration wins).
    pub resume: bool,
    /// Override the budget (steps), e.g. to extend a resumed run.
    pub steps: Option<usize>,
    /// Stop (with a checkpoint) after this step even if the budget is not spent (a time-boxed
    /// session; `--resume` continues it exactly).
    pub stop_after: Option<usize>,
    /// Show progress bars.
    pub progress: bool,
    /// The backend and device(s) to train on (`--device`, or `--devices` for data-parallel
    /// training, see [`super::parallel`]; Flex by default). A checkpoint written on one backend
    /// or device count resumes on any other.
    pub devices: TrainDevices,
}

/// What a finished run leaves.
pub struct RunOutcome {
    /// The configuration trained.
    pub config: TrainConfig,
    /// The trained modules.
    pub model: TrainModel,
    /// The optimiser (with its state).
    pub optim: burn::optim::ModuleOptimizer,
    /// Steps done and every validation.
    pub state: LoopState,
    /// The newest checkpoint folder.
    pub checkpoint: PathBuf,
}

impl std::fmt::Debug for RunOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOutcome")
            .field("state", &self.state)
            .field("checkpoint", &self.checkpoint)
            .finish_non_exhaustive()
    }
}

/// The default training device: the CPU `flex` backend with autodiff (see
/// [`super::TrainDevice`] for the others).
pub fn train_device() -> Device {
    Device::flex().autodiff()
}

/// Indices of the training frames of step `step`: each epoch is a permutation seeded by
/// `seed` and the epoch number, walked `batch` frames at a time.
pub fn batch_indices(seed: u64, step: usize, batch: usize, frames: usize) -> Vec<usize> {
    let permutation = |epoch: usize| {
        let mut order: Vec<usize> = (0..frames).collect();
        let mut rng = SplitMix64::new(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        for i in (1..frames).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        order
    };
    // A batch spans at most a few epochs: each permutation is built once, not per frame.
    let mut current: Option<(usize, Vec<usize>)> = None;
    (0..batch)
        .map(|j| {
            let g = step * batch + j;
            let (epoch, pos) = (g / frames.max(1), g % frames.max(1));
            if current.as_ref().is_none_or(|(e, _)| *e != epoch) {
                current = Some((epoch, permutation(epoch)));
            }
            current.as_ref().and_then(|(_, order)| order.get(pos).copied()).unwrap_or(0)
        })
        .collect()
}

const CSV_HEADER: &str = "step,lr,total,student_seg,teacher_seg,feature_kd,logit_kd";

fn csv_row(step: usize, lr: f64, l: &StepLosses) -> String {
    let opt = |v: Option<f32>| v.map(|v| v.to_string()).unwrap_or_default();
    format!(
        "{step},{lr},{},{},{},{},{}",
        l.total,
        l.student_seg,
        opt(l.teacher_seg),
        opt(l.feature_kd),
        opt(l.logit_kd)
    )
}

/// Reads `losses.csv` rows with a step `<= up_to` (all when `None`).
fn read_csv(path: &Path, up_to: Option<usize>) -> Result<Vec<Vec<Option<f64>>>> {
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let cells: Vec<Option<f64>> = line.split(',').map(|c| c.parse::<f64>().ok()).collect();
        let step = cells
            .first()
            .copied()
            .flatten()
            .ok_or_else(|| Error::format(path, format!("line {}: no step", n + 1)))?;
        if up_to.is_none_or(|u| step as usize <= u) {
            rows.push(cells);
        }
    }
    Ok(rows)
}

fn write_csv(path: &Path, rows: &[Vec<Option<f64>>]) -> Result<()> {
    let mut text = String::from(CSV_HEADER);
    text.push('\n');
    for r in rows {
        let cells: Vec<String> = r.iter().map(|c| c.map(|v| v.to_string()).unwrap_or_default()).collect();
        text.push_str(&cells.join(","));
        text.push('\n');
    }
    crate::onnx::write_atomic(path, text.as_bytes())
}

/// Writes `loss.png` (smoothed per-step terms, each times its weight in `config`, so they add
/// up to the total) and `miou.png` (validation mIoU per class, and the teacher's mIoU where
/// one trains).
pub fn write_plots(run_dir: &Path, state: &LoopState, config: &TrainConfig) -> Result<()> {
    let rows = read_csv(&run_dir.join("losses.csv"), None)?;
    let l = config.effective_loss();
    let weights = [1.0, l.student_seg_weight, l.teacher_seg_weight, l.feature_kd_weight, l.logit_kd_weight];
    let names = ["total", "student seg", "teacher seg", "feature kd (weighted)", "logit kd (weighted)"];
    let window = (rows.len() / 30).clamp(1, 50);
    let series: Vec<Series> = names
        .iter()
        .enumerate()
        .filter_map(|(k, name)| {
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| {
                    Some((r.first().copied().flatten()?, weights[k] * r.get(k + 2).copied().flatten()?))
                })
                .collect();
            (!pts.is_empty()).then(|| Series {
                name: name.to_string(),
                colour: PALETTE[k],
                points: smooth(&pts, window),
            })
        })
        .collect();
    write_plot(&run_dir.join("loss.png"), "training loss (moving average)", "step", &series, None)?;
    if let Some(first) = state.validations.first() {
        let mut series = vec![Series {
            name: "miou".into(),
            colour: PALETTE[0],
            points: state.validations.iter().map(|v| (v.step as f64, 100.0 * v.report.miou)).collect(),
        }];
        let teacher: Vec<(f64, f64)> = state
            .validations
            .iter()
            .filter_map(|v| Some((v.step as f64, 100.0 * v.teacher.as_ref()?.miou)))
            .collect();
        if !teacher.is_empty() {
            series.push(Series { name: "teacher miou".into(), colour: PALETTE[4], points: teacher });
        }
        for (c, name) in first.classes.iter().enumerate().skip(1) {
            series.push(Series {
                name: name.clone(),
                colour: PALETTE[c % PALETTE.len()],
                points: state
                    .validations
                    .iter()
                    .filter_map(|v| Some((v.step as f64, 100.0 * v.report.iou.get(c).copied().flatten()?)))
                    .collect(),
            });
        }
        write_plot(&run_dir.join("miou.png"), "validation iou (%)", "step", &series, Some((0.0, 100.0)))?;
    }
    Ok(())
}

fn validate_and_save(
    run_dir: &Path,
    config: &TrainConfig,
    model: &TrainModel,
    optim: &burn::optim::ModuleOptimizer,
    state: &mut LoopState,
    data: &PreparedSet,
    device: &Device,
) -> Result<PathBuf> {
    if !data.val.is_empty() {
        let report = evaluate(&model.student, &data.val, &data.layout, device)?;
        let teacher = evaluate_teacher(model, &data.val, &data.layout, device)?;
        state.validations.retain(|v| v.step != state.step);
        state.validations.push(ValidationMetrics {
            step: state.step,
            classes: config.student.classes.clone(),
            report,
            teacher,
        });
        let json = serde_json::to_string_pretty(&state.validations)
            .map_err(|e| Error::Internal(format!("metrics JSON: {e}")))?;
        crate::onnx::write_atomic(&run_dir.join("metrics.json"), json.as_bytes())?;
    }
    let dir = save_checkpoint(run_dir, config, model, optim, state)?;
    write_plots(run_dir, state, config)?;
    Ok(dir)
}

/// Trains on `data` following `config` (or the checkpoint's configuration when resuming).
pub fn train(config: &TrainConfig, data: &PreparedSet, options: &RunOptions) -> Result<RunOutcome> {
    let run_dir = &options.run_dir;
    std::fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
    let replicas = options.devices.open()?;
    let device = replicas.main().clone();
    if data.train.is_empty() {
        return Err(Error::InvalidArgument("training: no training frame".into()));
    }
    let resumed = if options.resume { latest_checkpoint(run_dir)? } else { None };
    let (config, model, mut optim, mut state) = match resumed {
        Some(dir) => {
            let c = load_checkpoint(&dir, &device)?;
            (c.config, c.model, c.optim, c.state)
        }
        None => {
            config.validate()?;
            let total_steps = config.total_steps(data.train.len());
            let model = TrainModel::init(config, &device)?;
            (
                config.clone(),
                model,
                optimizer(config),
                LoopState { step: 0, total_steps, validations: Vec::new() },
            )
        }
    };
    if let Some(steps) = options.steps {
        state.total_steps = steps;
    }
    let shards = replicas.shards(config.batch_size)?;
    replicas.check_precision(config.precision)?;
    config.save_checked(&run_dir.join(CONFIG_FILE))?;
    let csv_path = run_dir.join("losses.csv");
    write_csv(&csv_path, &read_csv(&csv_path, Some(state.step)).unwrap_or_default())?;
    let mut csv =
        std::fs::OpenOptions::new().append(true).open(&csv_path).map_err(|e| Error::io(&csv_path, e))?;
    let loss = config.effective_loss().init();
    let bar =
        if options.progress { ProgressBar::new(state.total_steps as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("training {bar:30} {pos}/{len} [{elapsed} < {eta}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(state.step as u64);
    let mut checkpoint = None;
    let plan = LoadPlan {
        frames: &data.train,
        layout: &data.layout,
        seed: config.seed,
        batch_size: config.batch_size,
        steps: state.step..state.total_steps,
        shards: &shards,
    };
    // The worker assembles the coming steps' batches while this thread trains.
    let model = std::thread::scope(|scope| -> Result<TrainModel> {
        let mut loader = Prefetch::spawn(scope, plan, PREFETCH_STEPS);
        let mut model = model;
        while state.step < state.total_steps {
            let lr = config.optim.learning_rate_at(state.step, state.total_steps);
            let host = loader.next_step()?;
            let batches = replicas.upload(host.shards)?;
            let scale = config.distillation_scale_at(state.step, state.total_steps);
            let step_loss = if scale < 1.0 { loss.with_distillation_scale(scale) } else { loss.clone() };
            let (next, losses, _) = replicas.step(model, &mut optim, &batches, &step_loss, lr, false)?;
            model = next;
            state.step += 1;
            writeln!(csv, "{}", csv_row(state.step, lr, &losses)).map_err(|e| Error::io(&csv_path, e))?;
            let last_miou = state
                .validations
                .last()
                .map(|v| format!(" val mIoU {:.1}", 100.0 * v.report.miou))
                .unwrap_or_default();
            bar.set_message(format!(
                "loss {:.3} (student {:.3}) lr {lr:.0e}{last_miou}",
                losses.total, losses.student_seg
            ));
            bar.inc(1);
            let stop = options.stop_after.is_some_and(|s| state.step >= s);
            if state.step % config.val_every == 0 || state.step == state.total_steps || stop {
                checkpoint =
                    Some(validate_and_save(run_dir, &config, &model, &optim, &mut state, data, &device)?);
            }
            if stop {
                break;
            }
        }
        Ok(model)
    })?;
    bar.finish_and_clear();
    let checkpoint = match checkpoint {
        Some(c) => c,
        None => match latest_checkpoint(run_dir)? {
            Some(c) => c,
            None => validate_and_save(run_dir, &config, &model, &optim, &mut state, data, &device)?,
        },
    };
    Ok(RunOutcome { config, model, optim, state, checkpoint })
}
