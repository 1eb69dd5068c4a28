//! `lidar2map`: the command line of the product.

use clap::{Parser, Subcommand};

mod cmd_export;
mod cmd_infer;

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
    /// Run a student model on one LiDAR sweep and draw the local map (PNG).
    Infer(cmd_infer::InferArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Export(args) => cmd_export::run(&args),
        Command::Infer(args) => cmd_infer::run(&args),
    };
    if let Err(e) = result {
        eprintln!("lidar2map: error [{}]: {e}", e.code() as u32);
        std::process::exit(1);
    }
}
