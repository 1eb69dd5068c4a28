//! `lidar2map`: the command line of the product. One file per subcommand.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench;
mod cmd_ablate;
mod cmd_demo;
mod cmd_eval;
mod cmd_export;
mod cmd_generate;
mod cmd_infer;
mod cmd_map;
mod cmd_train;
mod scene;
mod stage;

/// LiDAR-only semantic road maps (LiDAR2Map, CVPR 2023): data, training, export, inference.
#[derive(Debug, Parser)]
#[command(name = "lidar2map", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole product in one command: data, training with distillation, ONNX export, FP16
    /// inference in the SDK and a global map (each stage cached).
    Demo(cmd_demo::DemoArgs),
    /// Generate a synthetic driving dataset in the nuScenes layout (LiDAR, cameras, HD maps).
    Generate(cmd_generate::Args),
    /// Train the student with the camera teacher (or print a model summary with --summary).
    Train(cmd_train::TrainArgs),
    /// Equal-budget ablation: distillation modes and 2/4/6 BEV-FPD layers, as a markdown table.
    Ablate(cmd_ablate::AblateArgs),
    /// Export the student network to ONNX (FP32 and FP16).
    Export(cmd_export::ExportArgs),
    /// Run a student model on one LiDAR sweep and draw the local map (PNG).
    Infer(cmd_infer::InferArgs),
    /// Map one scene: the model over its keyframes, fused into a global map (tiles + PNG).
    Map(cmd_map::MapArgs),
    /// Evaluate a model on a dataset's scenes (nuScenes or Argoverse 2): per-class IoU and mIoU.
    Eval(cmd_eval::EvalArgs),
    /// Measure frames per second, per-stage time and SDK overhead of a model.
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => cmd_demo::run(&args),
        Command::Generate(args) => cmd_generate::run(args),
        Command::Train(args) => cmd_train::run(&args),
        Command::Ablate(args) => cmd_ablate::run(&args),
        Command::Export(args) => cmd_export::run(&args),
        Command::Infer(args) => cmd_infer::run(&args),
        Command::Map(args) => cmd_map::run(&args),
        Command::Eval(args) => cmd_eval::run(&args),
        Command::Bench(args) => bench::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lidar2map: error [{}]: {e}", e.code() as u32);
            ExitCode::FAILURE
        }
    }
}
