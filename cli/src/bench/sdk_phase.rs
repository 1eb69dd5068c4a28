//! Phase 1: the SDK's engine over every frame, alone on the machine. The engine is dropped
//! when the phase returns, so its session's intra-op threads are gone before the next phase.

use std::path::{Path, PathBuf};
use std::time::Instant;

use lidar2map::engine::{Engine, Provider};
use lidar2map::global_map::{GlobalMap, GlobalMapConfig};
use lidar2map::model_meta::ModelMeta;
use lidar2map::points::Point;
use lidar2map::pose::Pose;
use lidar2map::Result;

use super::input::PointSource;
use super::machine::vm_hwm_kib;
use super::{median, progress, BenchArgs};

/// One timed frame, seconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameSample {
    /// Reading the point file (0 for the synthetic sweep).
    pub read_s: f64,
    pub pillarize_s: f64,
    pub run_s: f64,
    /// The `Session::run` inside `run_s`.
    pub session_run_s: f64,
    pub softmax_argmax_s: f64,
    /// Read + pillarize + run + softmax / argmax.
    pub frame_s: f64,
    /// `GlobalMap::integrate` of the frame's local map, after the frame.
    pub warp_fuse_s: f64,
}

impl FrameSample {
    /// The frame without the read: what `Engine::infer_points` costs.
    pub fn infer_s(&self) -> f64 {
        self.pillarize_s + self.run_s + self.softmax_argmax_s
    }
}

/// Medians of each stage over the timed frames, seconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct StageMedians {
    pub read: Option<f64>,
    pub pillarize: f64,
    pub run: f64,
    pub softmax_argmax: f64,
    /// `GlobalMap::integrate` of the frame's local map (f16 tiles, a pose 5 m further each
    /// frame, as at 10 m/s and 2 Hz keyframes); not part of `frame`.
    pub warp_fuse: f64,
    /// Read (when a file is given) + pillarize + run + softmax / argmax, per frame.
    pub frame: f64,
    /// The same without the read: what `Engine::infer_points` costs.
    pub infer: f64,
    /// The `Session::run` inside the SDK's run stage.
    pub session_run: f64,
    /// Per frame, (pillarize + run + softmax / argmax) ÷ the `Session::run` inside it.
    pub overhead_paired: f64,
}

impl StageMedians {
    fn of(samples: &[FrameSample], with_read: bool) -> StageMedians {
        let column = |f: fn(&FrameSample) -> f64| median(samples.iter().map(f).collect());
        StageMedians {
            read: with_read.then(|| column(|s| s.read_s)),
            pillarize: column(|s| s.pillarize_s),
            run: column(|s| s.run_s),
            softmax_argmax: column(|s| s.softmax_argmax_s),
            warp_fuse: column(|s| s.warp_fuse_s),
            frame: column(|s| s.frame_s),
            infer: column(FrameSample::infer_s),
            session_run: column(|s| s.session_run_s),
            overhead_paired: median(
                samples
                    .iter()
                    .filter(|s| s.session_run_s > 0.0)
                    .map(|s| s.infer_s() / s.session_run_s)
                    .collect(),
            ),
        }
    }
}

/// What the SDK phase measured, and what the later phases need to do the same work.
#[derive(Debug)]
pub struct SdkRun {
    pub model: PathBuf,
    pub meta: ModelMeta,
    /// The provider the engine ran on.
    pub provider: Provider,
    /// The engine's intra-op threads (`None`: ONNX Runtime's default).
    pub threads: Option<usize>,
    pub load_s: f64,
    pub stages: StageMedians,
    pub points_source: String,
    pub points_given: usize,
    /// Points the engine pillarized and fed (inside the grid, after trimming).
    pub points_fed: usize,
    pub pillars: usize,
    /// The last frame's cloud fitted to the point budget as the engine fits it: the bare and Python phases'
    /// input (every frame reads the same file or sweep).
    pub cloud: Vec<Point>,
    /// Peak resident memory at the end of the phase, engine alive.
    pub peak_memory_kib: Option<u64>,
}

/// Runs the engine on `model` for the warm-up and timed frames of `args`.
pub fn run(args: &BenchArgs, model: &Path, label: Option<&str>) -> Result<SdkRun> {
    let provider = Provider::parse(&args.provider)?;
    let load_start = Instant::now();
    let mut builder = Engine::builder(model).with_provider(provider);
    if args.no_spin {
        builder = builder.with_spinning(false);
    }
    if let Some(t) = args.threads {
        builder = builder.with_threads(t);
    }
    let engine = builder.commit()?;
    let load_s = load_start.elapsed().as_secs_f64();
    let meta = engine.meta().clone();
    let source = PointSource::from_args(args)?;
    let mut global_map =
        GlobalMap::new(GlobalMapConfig::new(meta.classes.clone(), f64::from(meta.grid.resolution_m)))?;

    let total = args.warmup + args.frames;
    let bar = progress::frames(total, "sdk", label, args.json);
    let mut samples = Vec::with_capacity(args.frames);
    let mut last = None;
    for i in 0..total {
        bar.set_message(if i < args.warmup { "warm-up" } else { "timed" });
        let t0 = Instant::now();
        let points = source.frame()?;
        let read = t0.elapsed();
        let (map, timings) = engine.infer_points(&points)?;
        let frame = t0.elapsed();
        let pose = Pose::from_xy_yaw(5.0 * i as f64, 0.0, 0.0);
        let t1 = Instant::now();
        global_map.integrate((&map).into(), &pose)?;
        let warp_fuse = t1.elapsed();
        if i >= args.warmup {
            samples.push(FrameSample {
                read_s: if source.is_file() { read.as_secs_f64() } else { 0.0 },
                pillarize_s: timings.pillarize.as_secs_f64(),
                run_s: timings.run.as_secs_f64(),
                session_run_s: timings.session_run.as_secs_f64(),
                softmax_argmax_s: timings.softmax_argmax.as_secs_f64(),
                frame_s: frame.as_secs_f64(),
                warp_fuse_s: warp_fuse.as_secs_f64(),
            });
        }
        if i + 1 == total {
            let cloud = lidar2map::points::budget::fit_to_budget(
                &points,
                &meta.grid,
                meta.sweeps.max_points as usize,
            )
            .0
            .into_owned();
            last = Some((cloud, timings.stats));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (cloud, stats) = last.unwrap_or_default();
    Ok(SdkRun {
        model: model.to_path_buf(),
        provider: engine.provider(),
        threads: engine.threads(),
        load_s,
        stages: StageMedians::of(&samples, source.is_file()),
        points_source: source.describe(),
        points_given: stats.points_given,
        points_fed: stats.pillarization.kept,
        pillars: stats.pillars,
        cloud,
        peak_memory_kib: vm_hwm_kib(),
        meta,
    })
}
