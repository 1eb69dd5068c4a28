//! `lidar2map bench`: frames per second of a model against the paper's 35 FPS, where the time
//! goes (read, pillarize, run, softmax / argmax; then the warp + fuse of each local map into a
//! global map, reported beside the frame), model GFLOPs and achieved GFLOP/s, the SDK's
//! overhead over a bare ONNX Runtime `Session::run` on the same input, peak memory and the
//! machine.
//!
//! The SDK overhead is measured twice. The headline figure is paired: each frame's
//! pillarize + run + softmax / argmax divided by the `Session::run` inside that frame's run
//! (the same session, the same input), then the median over frames. The cross-check divides
//! the median frame by the median of a bare `Session::run` on a second session of the same
//! model, fed the same input each frame; two sessions differ in speed by a few per cent from
//! run to run on a busy host, which is why it is not the headline.
//!
//! The GFLOPs are counted from the ONNX graph ([`lidar2map_export::onnx::flops`]: 2 x the MACs
//! of `Conv`, `ConvTranspose`, `MatMul` and `Gemm`, shapes propagated with the number of points
//! fed to the model in the last frame), so any exported model gets a number, FP32 and FP16
//! alike; a graph the counter cannot follow reports the GFLOPs as unknown, with the reason.
//! When the metadata's `train_config` holds a student configuration, the analytical count
//! ([`lidar2map_export::model::macs::student_cost`]) is a cross-check: a difference is printed
//! (the two agree exactly on the exporter's students). The JSON adds `elementwise_gops` (output
//! elements of the other arithmetic nodes, 10^9), `gflops_config` and `gflops_error`.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use lidar2map::engine::{runtime, Engine, Provider};
use lidar2map::global_map::{GlobalMap, GlobalMapConfig};
use lidar2map::model_meta::{
    ModelMeta, Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, POINT_FEATURES,
};
use lidar2map::pillars::Pillars;
use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map::pose::Pose;
use lidar2map::{Error, Result};
use lidar2map_export::model::macs::student_cost;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::flops;
use ort::session::Session;
use ort::value::{Tensor, TensorRef};

/// The paper's headline throughput (vehicle setting, RTX 2080Ti), frames per second.
pub const TARGET_FPS: f64 = 35.0;

/// Arguments of `lidar2map bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// The model (an exported student, FP32 or FP16).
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
    /// Skip the bare `Session::run` on a second session (halves the time on large models; the
    /// paired SDK overhead is still reported, its cross-check is not).
    #[arg(long)]
    pub no_bare: bool,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// Medians of each stage over the timed frames, seconds.
#[derive(Clone, Copy, Debug, Default)]
struct StageMedians {
    read: Option<f64>,
    pillarize: f64,
    run: f64,
    softmax_argmax: f64,
    /// `GlobalMap::integrate` of the frame's local map (f16 tiles, a pose 5 m further each
    /// frame, as at 10 m/s and 2 Hz keyframes); not part of `frame`.
    warp_fuse: f64,
    /// Read (when a file is given) + pillarize + run + softmax / argmax, per frame.
    frame: f64,
    /// The same without the read: what `Engine::infer_points` costs.
    infer: f64,
    /// A bare `Session::run` on the same input, no checks, no conversion, no output copy.
    bare_run: f64,
    /// The `Session::run` inside the SDK's run stage.
    session_run: f64,
    /// Per frame, (pillarize + run + softmax / argmax) ÷ the `Session::run` inside it.
    overhead_paired: f64,
}

/// Runs the benchmark and prints the report.
pub fn run(args: &BenchArgs) -> Result<()> {
    if args.frames == 0 {
        return Err(Error::InvalidArgument("bench --frames: expected at least 1, found 0".into()));
    }
    let provider = Provider::parse(&args.provider)?;
    let load_start = Instant::now();
    let mut builder = Engine::builder(&args.model).with_provider(provider);
    if args.no_spin {
        builder = builder.with_spinning(false);
    }
    if let Some(t) = args.threads {
        builder = builder.with_threads(t);
    }
    let engine = builder.commit()?;
    let load_s = load_start.elapsed().as_secs_f64();
    let meta = engine.meta().clone();

    let format = match (&args.points, &args.format) {
        (Some(_), Some(name)) => Some(parse_format(name)?),
        (Some(path), None) => Some(PointFormat::from_path(path)?),
        (None, _) => None,
    };
    let synthetic = synthetic_sweep(34_688);
    let load_points = |path: &Path, format: PointFormat| read_points(path, format).map(|c| c.points);

    let mut bare = if args.no_bare { None } else { Some(bare_session(&engine, args.threads, args.no_spin)?) };
    let total = args.warmup + args.frames;
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} frames [{elapsed} < {eta}] {msg}")
            .unwrap_or_else(|_| ProgressBar::new(0).style()),
    );
    if args.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut global_map =
        GlobalMap::new(GlobalMapConfig::new(meta.classes.clone(), f64::from(meta.grid.resolution_m)))?;
    let mut samples: Vec<[f64; 8]> = Vec::with_capacity(args.frames);
    let mut points_fed = 0usize;
    let mut points_given = 0usize;
    for i in 0..total {
        bar.set_message(if i < args.warmup { "warm-up" } else { "timed" });
        let t0 = Instant::now();
        let owned;
        let points: &[Point] = match (&args.points, format) {
            (Some(path), Some(format)) => {
                owned = load_points(path, format)?;
                &owned
            }
            _ => &synthetic,
        };
        let read = t0.elapsed();
        let (map, timings) = engine.infer_points(points)?;
        let frame = t0.elapsed();
        let pose = Pose::from_xy_yaw(5.0 * i as f64, 0.0, 0.0);
        let t1 = Instant::now();
        global_map.integrate((&map).into(), &pose)?;
        let warp_fuse = t1.elapsed();
        // The bare run on the same input, pillarized outside the timed region.
        let kept = &points[..points.len().min(meta.sweeps.max_points as usize)];
        let pillars = lidar2map::pillars::pillarize(kept, &meta.grid)?;
        let bare_s = match bare.as_mut() {
            Some(session) => bare_run(session, &meta, &pillars)?.as_secs_f64(),
            None => 0.0,
        };
        points_fed = pillars.num_points();
        points_given = timings.stats.points_given;
        if i >= args.warmup {
            let read_s = if args.points.is_some() { read.as_secs_f64() } else { 0.0 };
            samples.push([
                read_s,
                timings.pillarize.as_secs_f64(),
                timings.run.as_secs_f64(),
                timings.softmax_argmax.as_secs_f64(),
                frame.as_secs_f64(),
                bare_s,
                warp_fuse.as_secs_f64(),
                timings.session_run.as_secs_f64(),
            ]);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();

    let column = |k: usize| median(samples.iter().map(|s| s[k]).collect());
    let stages = StageMedians {
        read: args.points.is_some().then(|| column(0)),
        pillarize: column(1),
        run: column(2),
        softmax_argmax: column(3),
        frame: column(4),
        infer: median(samples.iter().map(|s| s[1] + s[2] + s[3]).collect()),
        bare_run: column(5),
        warp_fuse: column(6),
        session_run: column(7),
        overhead_paired: median(
            samples.iter().filter(|s| s[7] > 0.0).map(|s| (s[1] + s[2] + s[3]) / s[7]).collect(),
        ),
    };
    // `train_config` is a student configuration (untrained exports) or a whole training
    // configuration whose `student` field is one (`export --run`).
    let config: Option<StudentConfig> = serde_json::from_str(&meta.train_config).ok().or_else(|| {
        let value: serde_json::Value = serde_json::from_str(&meta.train_config).ok()?;
        serde_json::from_value(value.get("student")?.clone()).ok()
    });
    // Before counting: parsing the model again must not raise the benchmark's peak memory.
    let peak_memory_kib = vm_hwm_kib();
    let counted = flops::count_file(engine.model_path(), points_fed);
    let report = Report {
        model: &args.model,
        meta: &meta,
        provider: engine.provider(),
        threads: engine.threads(),
        frames: args.frames,
        warmup: args.warmup,
        points_source: match &args.points {
            Some(p) => p.display().to_string(),
            None => "synthetic 32-beam sweep".to_string(),
        },
        points_given,
        points_fed,
        load_s,
        stages,
        gflops: counted.as_ref().ok().map(|c| c.gflops()),
        elementwise_gops: counted.as_ref().ok().map(|c| c.elementwise_outputs() as f64 * 1e-9),
        gflops_error: counted.as_ref().err().map(|e| e.to_string()),
        gflops_config: config.as_ref().map(|c| student_cost(c, points_fed).gflops()),
        peak_memory_kib,
        machine: Machine::describe(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report.to_json()).unwrap_or_default());
    } else {
        report.print();
    }
    Ok(())
}

fn parse_format(name: &str) -> Result<PointFormat> {
    match name.to_ascii_lowercase().as_str() {
        "nuscenes" => Ok(PointFormat::NuScenesBin),
        "kitti" => Ok(PointFormat::KittiBin),
        "pcd" => Ok(PointFormat::Pcd),
        "av2" => Ok(PointFormat::Av2Feather),
        other => Err(Error::InvalidArgument(format!(
            "bench --format: expected nuscenes, kitti, pcd or av2, found {other:?}"
        ))),
    }
}

/// A plain ONNX Runtime session of the engine's model, configured like the engine's.
fn bare_session(engine: &Engine, threads: Option<usize>, no_spin: bool) -> Result<Session> {
    let env = runtime::environment(None)?;
    let setup = |e: String| Error::Internal(format!("configuring the bare ONNX Runtime session: {e}"));
    let mut builder = Session::builder(&env).map_err(|e| setup(e.to_string()))?;
    builder = builder.with_inter_threads(1).map_err(|e| setup(e.to_string()))?;
    if let Some(t) = threads {
        builder = builder.with_intra_threads(t).map_err(|e| setup(e.to_string()))?;
    }
    if no_spin {
        builder = builder.with_intra_op_spinning(false).map_err(|e| setup(e.to_string()))?;
    }
    lidar2map::engine::provider::register(&mut builder, engine.provider())?;
    let path = engine.model_path();
    builder.commit_from_file(path).map_err(|e| Error::Model {
        path: path.to_path_buf(),
        what: format!("ONNX Runtime cannot load it for the bare session: {e}"),
    })
}

/// Times one bare `Session::run` on `pillars` (inputs built before the clock starts).
fn bare_run(session: &mut Session, meta: &ModelMeta, pillars: &Pillars) -> Result<Duration> {
    let n = pillars.num_points();
    let width = POINT_FEATURES.len();
    let err = |e: ort::Error| Error::Inference(format!("bare session run: {e}"));
    let index = TensorRef::from_array_view(([n, 1usize], pillars.cell_index.as_slice())).map_err(err)?;
    let elapsed = match meta.precision {
        Precision::Fp32 => {
            let features =
                TensorRef::from_array_view(([n, width], pillars.features.as_slice())).map_err(err)?;
            let t = Instant::now();
            let out =
                session.run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index]);
            let elapsed = t.elapsed();
            out.map_err(err)?;
            elapsed
        }
        Precision::Fp16 => {
            let halves: Vec<half::f16> = pillars.features.iter().map(|&v| half::f16::from_f32(v)).collect();
            let features = Tensor::from_array(([n, width], halves)).map_err(err)?;
            let t = Instant::now();
            let out =
                session.run(ort::inputs![INPUT_POINT_FEATURES => features, INPUT_POINT_CELL_INDEX => index]);
            let elapsed = t.elapsed();
            out.map_err(err)?;
            elapsed
        }
    };
    Ok(elapsed)
}

/// A deterministic synthetic sweep in the ego frame: 32 beams from 1.84 m height hitting a
/// flat ground or a wall ring at 25 m, intensities varying with azimuth.
fn synthetic_sweep(num_points: usize) -> Vec<Point> {
    const BEAMS: usize = 32;
    const SENSOR_HEIGHT_M: f32 = 1.84;
    let per_beam = num_points.div_ceil(BEAMS);
    (0..num_points)
        .map(|i| {
            let beam = i % BEAMS;
            let azimuth_rad = (i / BEAMS) as f32 / per_beam as f32 * std::f32::consts::TAU;
            // Beams from -30 deg to +10 deg elevation, like an HDL-32E.
            let elevation_rad = (-30.0 + 40.0 * beam as f32 / (BEAMS - 1) as f32).to_radians();
            let range_m = if elevation_rad < -0.02 { SENSOR_HEIGHT_M / -elevation_rad.tan() } else { 25.0 };
            let range_m = range_m.min(25.0);
            let z_m = SENSOR_HEIGHT_M + range_m * elevation_rad.tan();
            Point {
                x_m: range_m * azimuth_rad.cos(),
                y_m: range_m * azimuth_rad.sin(),
                z_m,
                intensity: (azimuth_rad * 7.0).sin().abs() * 100.0,
                time_lag_s: 0.0,
            }
        })
        .collect()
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

/// Peak resident memory of this process (`VmHWM` in /proc/self/status), KiB.
fn vm_hwm_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// What the benchmark ran on.
struct Machine {
    cpu: String,
    cores: usize,
    load_average: String,
    ort_build: String,
}

impl Machine {
    fn describe() -> Machine {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".to_string());
        let load_average = std::fs::read_to_string("/proc/loadavg")
            .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
            .unwrap_or_else(|_| "unknown".to_string());
        Machine {
            cpu,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            load_average,
            ort_build: ort::info().to_string(),
        }
    }
}

/// Everything the benchmark found.
struct Report<'a> {
    model: &'a Path,
    meta: &'a ModelMeta,
    provider: Provider,
    threads: Option<usize>,
    frames: usize,
    warmup: usize,
    points_source: String,
    points_given: usize,
    points_fed: usize,
    load_s: f64,
    stages: StageMedians,
    /// Counted from the ONNX graph at `points_fed` points; `None` when the graph cannot be
    /// followed (`gflops_error` says why).
    gflops: Option<f64>,
    /// Output elements of the arithmetic nodes that are not MACs, 10^9.
    elementwise_gops: Option<f64>,
    gflops_error: Option<String>,
    /// The analytical count from the metadata's student configuration, if it has one.
    gflops_config: Option<f64>,
    peak_memory_kib: Option<u64>,
    machine: Machine,
}

impl Report<'_> {
    fn fps(&self) -> f64 {
        if self.stages.frame > 0.0 {
            1.0 / self.stages.frame
        } else {
            0.0
        }
    }

    fn achieved_gflops_per_s(&self) -> Option<f64> {
        self.gflops.filter(|_| self.stages.run > 0.0).map(|g| g / self.stages.run)
    }

    /// Per frame, the whole frame (without the read) ÷ its own `Session::run`; the median.
    fn sdk_overhead(&self) -> Option<f64> {
        (self.stages.overhead_paired > 0.0).then_some(self.stages.overhead_paired)
    }

    /// The median whole frame (without the read) ÷ the median bare run on a second session;
    /// `None` without a bare run.
    fn sdk_overhead_vs_bare(&self) -> Option<f64> {
        (self.stages.bare_run > 0.0).then(|| self.stages.infer / self.stages.bare_run)
    }

    fn to_json(&self) -> serde_json::Value {
        let s = &self.stages;
        serde_json::json!({
            "model": self.model.display().to_string(),
            "precision": format!("{:?}", self.meta.precision).to_lowercase(),
            "grid": { "rows": self.meta.grid.rows(), "cols": self.meta.grid.cols(), "resolution_m": self.meta.grid.resolution_m },
            "provider": self.provider.name(),
            "threads": self.threads,
            "frames": self.frames,
            "warmup": self.warmup,
            "points_source": self.points_source,
            "points_given": self.points_given,
            "points_fed": self.points_fed,
            "load_s": self.load_s,
            "fps": self.fps(),
            "target_fps": TARGET_FPS,
            "meets_target": self.fps() >= TARGET_FPS,
            "median_s": {
                "read": s.read,
                "pillarize": s.pillarize,
                "run": s.run,
                "session_run": s.session_run,
                "softmax_argmax": s.softmax_argmax,
                "frame": s.frame,
                "warp_fuse": s.warp_fuse,
                "infer": s.infer,
                "bare_session_run": (s.bare_run > 0.0).then_some(s.bare_run),
            },
            "gflops": self.gflops,
            "elementwise_gops": self.elementwise_gops,
            "gflops_error": self.gflops_error,
            "gflops_config": self.gflops_config,
            "achieved_gflops_per_s": self.achieved_gflops_per_s(),
            "sdk_overhead_ratio": self.sdk_overhead(),
            "sdk_overhead_vs_bare_ratio": self.sdk_overhead_vs_bare(),
            "peak_memory_kib": self.peak_memory_kib,
            "machine": {
                "cpu": self.machine.cpu,
                "cores": self.machine.cores,
                "load_average": self.machine.load_average,
                "onnxruntime": self.machine.ort_build,
                "onnxruntime_expected_version": runtime::ORT_VERSION,
            },
        })
    }

    fn print(&self) {
        let s = &self.stages;
        let ms = |v: f64| format!("{:9.2} ms", v * 1e3);
        println!(
            "model      {} ({:?}, {} x {} cells at {} m)",
            self.model.display(),
            self.meta.precision,
            self.meta.grid.rows(),
            self.meta.grid.cols(),
            self.meta.grid.resolution_m
        );
        println!(
            "machine    {}, {} cores, load average {}",
            self.machine.cpu, self.machine.cores, self.machine.load_average
        );
        println!(
            "runtime    {} (expected {}), provider {}, threads {}",
            self.machine.ort_build,
            runtime::ORT_VERSION,
            self.provider,
            self.threads.map_or("default".to_string(), |t| t.to_string())
        );
        println!(
            "input      {}: {} points given, {} fed to the model",
            self.points_source, self.points_given, self.points_fed
        );
        println!(
            "frames     {} timed after {} warm-up (medians); model load {:.2} s",
            self.frames, self.warmup, self.load_s
        );
        println!();
        let verdict = if self.fps() >= TARGET_FPS { "meets" } else { "below" };
        println!("FPS        {:9.2}   ({verdict} the {TARGET_FPS} FPS target)", self.fps());
        if let Some(read) = s.read {
            println!("  read           {}", ms(read));
        }
        println!("  pillarize      {}", ms(s.pillarize));
        println!("  run            {}", ms(s.run));
        println!("    Session::run {}   (inside the run)", ms(s.session_run));
        println!("  softmax/argmax {}", ms(s.softmax_argmax));
        println!("  whole frame    {}", ms(s.frame));
        if s.bare_run > 0.0 {
            println!(
                "  bare run       {}   (Session::run alone on a second session, same input)",
                ms(s.bare_run)
            );
        }
        println!(
            "  warp + fuse    {}   (into a global map, f16; after the frame, not in it)",
            ms(s.warp_fuse)
        );
        match self.sdk_overhead() {
            Some(r) => println!(
                "SDK overhead     {r:.3} x   (pillarize + run + softmax/argmax ÷ the Session::run in it, per frame)"
            ),
            None => println!("SDK overhead     not measured (Session::run took no measurable time)"),
        }
        if let Some(r) = self.sdk_overhead_vs_bare() {
            println!("                 {r:.3} x   against the bare run on a second session (medians)");
        }
        match (self.gflops, self.achieved_gflops_per_s()) {
            (Some(g), Some(r)) => println!(
                "model            {g:.2} GFLOP per frame (2 x MACs, from the ONNX graph), {r:.1} GFLOP/s \
                 achieved in the run"
            ),
            (Some(g), None) => {
                println!("model            {g:.2} GFLOP per frame (2 x MACs, from the ONNX graph)")
            }
            (None, _) => println!(
                "model            GFLOPs unknown: {}",
                self.gflops_error.as_deref().unwrap_or("no count")
            ),
        }
        if let Some(e) = self.elementwise_gops {
            println!(
                "                 {e:.3} G elementwise outputs (batch norms, ReLUs, additions, resizes, ...)"
            );
        }
        if let (Some(graph), Some(config)) = (self.gflops, self.gflops_config) {
            if (graph - config).abs() > 1e-9 {
                println!(
                    "cross-check      the student config in the metadata gives {config:.4} GFLOP, the graph \
                     {graph:.4}: the model differs from its config"
                );
            }
        }
        match self.peak_memory_kib {
            Some(k) => println!("peak memory      {:.1} MiB (VmHWM)", k as f64 / 1024.0),
            None => println!("peak memory      unknown (/proc/self/status unreadable)"),
        }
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

    #[test]
    fn synthetic_sweep_lies_in_the_map_grid() {
        let points = synthetic_sweep(34_688);
        assert_eq!(points.len(), 34_688);
        let grid = lidar2map::GridSpec::MAP_SETTING;
        let inside = points.iter().filter(|p| grid.cell_of(p.x_m, p.y_m, p.z_m).is_some()).count();
        assert!(inside > points.len() / 2, "{inside}");
    }
}
