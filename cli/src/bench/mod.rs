//! `lidar2map bench`: frames per second of a model against the paper's 35 FPS, where the time
//! goes (read, pillarize, run, softmax / argmax; then the warp + fuse of each local map into a
//! global map, reported beside the frame), model GFLOPs and achieved GFLOP/s, the SDK's
//! overhead over a bare ONNX Runtime `Session::run` on the same input, peak memory and the
//! machine.
//!
//! # Phases
//! One ONNX Runtime session is alive at a time, so no idle session's spinning intra-op threads
//! take cores from the measured one:
//! 1. **SDK** ([`sdk_phase`]): the engine runs every frame (warm-up, then timed); the headline
//!    FPS is its own frame rate. Then the engine is dropped, and its session's threads with it.
//! 2. **bare** ([`bare`], unless `--no-bare`): a fresh plain session of the same model, built
//!    like the engine's, runs `Session::run` alone on the same cloud (pillarized before the
//!    clock starts), as many frames after as many warm-ups; dropped after.
//! 3. **Python** ([`python`], with `--python-baseline`): `tests/python/bench_baseline.py`, what
//!    a user would write instead (numpy features + Python onnxruntime + numpy softmax /
//!    argmax), on the same cloud, model, threads and spinning; its features are checked
//!    against the SDK's in the same run.
//!
//! `--all-precisions` runs the three phases for each `student.<precision>.onnx` beside the
//! model, one after another ([`compare`]).
//!
//! # SDK overhead
//! The headline figure is paired: each frame's pillarize + run + softmax / argmax divided by
//! the `Session::run` inside that frame's run (the same session, the same input), then the
//! median over frames. The cross-check divides the median frame (without the read) by the
//! median bare `Session::run` of phase 2.
//!
//! # GFLOPs
//! Counted from the ONNX graph ([`lidar2map_export::onnx::flops`]: 2 x the MACs of `Conv`,
//! `ConvTranspose`, `MatMul` and `Gemm`, shapes propagated with the number of points fed to
//! the model), so any exported model gets a number, whatever its precision; a graph the
//! counter cannot follow reports the GFLOPs as unknown, with the reason. When the metadata's
//! `train_config` holds a student configuration, the analytical count
//! ([`lidar2map_export::model::macs::student_cost`]) is a cross-check: a difference is printed
//! (the two agree exactly on the exporter's students). The JSON adds `elementwise_gops`
//! (output elements of the other arithmetic nodes, 10^9), `gflops_config` and `gflops_error`.

mod bare;
mod compare;
mod input;
mod machine;
mod progress;
mod python;
mod report;
mod sdk_phase;

use std::path::{Path, PathBuf};

use clap::Args;
use lidar2map::{Error, Result};

use report::Report;

/// The paper's headline throughput (vehicle setting, RTX 2080Ti), frames per second.
pub const TARGET_FPS: f64 = 35.0;

/// Arguments of `lidar2map bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The model (an exported student: FP32, FP16 or INT8).
    #[arg(long)]
    pub model: PathBuf,
    /// Intra-op threads of the ONNX Runtime session (default: ONNX Runtime's choice).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Turn off ONNX Runtime's spinning of idle intra-op threads (helps when all cores are
    /// threads and other work shares them).
    #[arg(long)]
    pub no_spin: bool,
    /// Timed frames (the medians are over these).
    #[arg(long, default_value_t = 20)]
    pub frames: usize,
    /// Untimed warm-up frames before them.
    #[arg(long, default_value_t = 2)]
    pub warmup: usize,
    /// A point file read every frame (format from its name, see `--format`); default: a
    /// synthetic 32-beam sweep of 34,688 points generated once (no read stage).
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// The point file's format (nuscenes, kitti, pcd, av2); default: from the file name.
    #[arg(long)]
    pub format: Option<String>,
    /// Execution provider: cpu, cuda or tensorrt (the GPU ones need an sdk built with the
    /// feature and a GPU build of ONNX Runtime through ORT_DYLIB_PATH).
    #[arg(long, default_value = "cpu")]
    pub provider: String,
    /// Skip the bare `Session::run` phase after the SDK's (the paired SDK overhead is still
    /// reported, its cross-check is not).
    #[arg(long)]
    pub no_bare: bool,
    /// Benchmark every `student.fp32.onnx`, `student.fp16.onnx`, `student.int8.onnx` found in
    /// the model's folder, one after another, and say which precision is fastest here.
    #[arg(long)]
    pub all_precisions: bool,
    /// After the SDK, time the pipeline a user would write instead (numpy pre-processing +
    /// Python onnxruntime, `tests/python/bench_baseline.py`) on the same cloud, model and
    /// threads, and print SDK FPS ÷ Python FPS. Python: $LIDAR2MAP_PYTHON or <repo>/.venv.
    #[arg(long)]
    pub python_baseline: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Runs the benchmark and prints the report.
pub fn run(args: &BenchArgs) -> Result<()> {
    if args.frames == 0 {
        return Err(Error::InvalidArgument("bench --frames: expected at least 1, found 0".into()));
    }
    if args.threads == Some(0) {
        return Err(Error::InvalidArgument("bench --threads: expected at least 1, found 0".into()));
    }
    if args.python_baseline {
        python::locate()?;
    }
    if args.all_precisions {
        return compare::run(args);
    }
    let report = bench_model(args, &args.model, None)?;
    if args.json {
        print_json(&report.to_json());
    } else {
        report.print();
    }
    Ok(())
}

/// Every phase on one model; `label` prefixes the progress bars (`--all-precisions`).
fn bench_model(args: &BenchArgs, model: &Path, label: Option<&str>) -> Result<Report> {
    let sdk = sdk_phase::run(args, model, label)?;
    let bare = if args.no_bare { None } else { Some(bare::run(args, &sdk, label)?) };
    let python = if args.python_baseline { Some(python::run(args, &sdk, label)?) } else { None };
    Ok(Report::new(args, model, sdk, bare, python))
}

fn print_json(value: &serde_json::Value) {
    println!("{}", serde_json::to_string_pretty(value).unwrap_or_default());
}

/// The median of `values` (0 for none).
fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    match values.len() {
        0 => 0.0,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(vec![]), 0.0);
    }
}
