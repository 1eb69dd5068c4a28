//! `lidar2map ablate`: equal-budget runs of the distillation modes (the paper's Tab. 6) and of
//! 2 / 4 / 6 BEV-FPD layers (Tab. 7), written as a markdown table.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Dataset;
use lidar2map_export::model::params::trainable_params;
use lidar2map_export::train::{prepare_dataset, train, Distillation, RunOptions, TrainConfig, TrainDevice};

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
    /// Output folder: one run folder per variant and `ablation.md`.
    #[arg(long)]
    pub out: PathBuf,
    /// Steps per variant (equal budgets).
    #[arg(long)]
    pub steps: usize,
    /// Backend and device to train on: flex, wgpu[:N|:cpu], cuda[:N] or rocm[:N].
    #[arg(long, default_value = "flex")]
    pub device: String,
}

/// The variants: (name, distillation mode, FPD layers).
fn variants(base_layers: usize) -> Vec<(String, Distillation, usize)> {
    let mut v: Vec<(String, Distillation, usize)> = Distillation::ALL
        .into_iter()
        .map(|d| (format!("{} ({base_layers}-layer FPD)", d.name()), d, base_layers))
        .collect();
    for layers in [2, 4, 6] {
        if layers != base_layers {
            v.push((format!("all ({layers}-layer FPD)"), Distillation::All, layers));
        }
    }
    v
}

/// Runs the ablation.
pub fn run(args: &AblateArgs) -> Result<()> {
    if args.steps == 0 {
        return Err(Error::InvalidArgument("ablate: --steps must be >= 1".into()));
    }
    let device = TrainDevice::parse(&args.device)?;
    device.open()?;
    let base = TrainConfig::preset(&args.preset)?;
    let mut dataset = Dataset::open(&args.data, args.version.as_deref())?;
    let described = dataset.describe();
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let mut table = String::from("| variant | student params | ");
    let classes = base.student.classes.clone();
    for c in classes.iter().skip(1) {
        let _ = write!(table, "{c} IoU | ");
    }
    table.push_str("mIoU | train time (s) |\n|---|---:|");
    table.push_str(&"---:|".repeat(classes.len() + 1));
    table.push('\n');
    for (name, mode, layers) in variants(base.student.fpd_layers) {
        let mut config = base.clone();
        config.distillation = mode;
        config.student.fpd_layers = layers;
        config.steps = args.steps;
        config.epochs = None;
        config.val_every = args.steps;
        let slug: String = name.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
        let run_dir = args.out.join(&slug);
        let set = prepare_dataset(&mut dataset, &config, &args.out.join("prepared"))?;
        let start = Instant::now();
        let options =
            RunOptions { run_dir, resume: false, steps: None, stop_after: None, progress: true, device };
        let outcome = train(&config, &set, &options)?;
        let seconds = start.elapsed().as_secs_f64();
        let report =
            outcome.state.validations.last().map(|v| v.report.clone()).ok_or_else(|| {
                Error::InvalidArgument("ablate: the dataset has no validation scene".into())
            })?;
        let _ = write!(table, "| {name} | {} | ", trainable_params(&outcome.model.student));
        for c in 1..classes.len() {
            let iou = report.iou.get(c).copied().flatten();
            let _ = write!(
                table,
                "{} | ",
                iou.map(|v| format!("{:.1}", 100.0 * v)).unwrap_or_else(|| "-".into())
            );
        }
        let _ = writeln!(table, "{:.1} | {seconds:.0} |", 100.0 * report.miou);
        println!("{name}: mIoU {:.1} % in {seconds:.0} s", 100.0 * report.miou);
        write_table(&args.out, &table, args.steps, &args.preset, &described)?;
    }
    print!("{table}");
    Ok(())
}

fn write_table(out: &std::path::Path, table: &str, steps: usize, preset: &str, dataset: &str) -> Result<()> {
    let text = format!(
        "# Ablation ({preset}, {steps} steps each, dataset {dataset})\n\n\
         Validation IoU (%) of the student, argmax, summed over the validation keyframes.\n\n{table}"
    );
    let path = out.join("ablation.md");
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
}
