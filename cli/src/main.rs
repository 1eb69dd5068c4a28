//! `lidar2map`: the command line of the product.

use clap::{Parser, Subcommand};

mod cmd_ablate;
mod cmd_export;
mod cmd_train;

/// LiDAR-only semantic road maps (LiDAR2Map): export, inference and mapping.
#[derive(Debug, Parser)]
#[command(name = "lidar2map", version, about)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Export the student network to ONNX (FP32 and FP16).
    Export(cmd_export::ExportArgs),
    /// Train the student with the camera teacher (or print a model summary with --summary).
    Train(cmd_train::TrainArgs),
    /// Equal-budget ablation: distillation modes and 2/4/6 BEV-FPD layers, as a markdown table.
    Ablate(cmd_ablate::AblateArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Export(args) => cmd_export::run(&args),
        Command::Train(args) => cmd_train::run(&args),
        Command::Ablate(args) => cmd_ablate::run(&args),
    };
    if let Err(e) = result {
        eprintln!("lidar2map: error [{}]: {e}", e.code() as u32);
        std::process::exit(1);
    }
}
