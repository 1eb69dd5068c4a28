//! `lidar2map`: the command line of the product. One file per subcommand.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd_export;
mod cmd_generate;

/// LiDAR-only semantic road maps (LiDAR2Map, CVPR 2023): data, training, export, inference.
#[derive(Debug, Parser)]
#[command(name = "lidar2map", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Generate a synthetic driving dataset in the nuScenes layout (LiDAR, cameras, HD maps).
    Generate(cmd_generate::Args),
    /// Export the student network to ONNX (FP32 and FP16).
    Export(cmd_export::ExportArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Generate(args) => cmd_generate::run(args),
        Command::Export(args) => cmd_export::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lidar2map: error [{}]: {e}", e.code() as u32);
            ExitCode::FAILURE
        }
    }
}
