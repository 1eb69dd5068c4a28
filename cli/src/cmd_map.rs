//! `lidar2map map`: a student model over one scene's frames (nuScenes keyframes, Argoverse 2
//! sweeps), fused into a global map.

use std::path::PathBuf;

use clap::Args;
use lidar2map::engine::{Engine, Provider};
use lidar2map::global_map::Storage;
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Dataset;
use lidar2map_export::onnx::write_atomic;

use crate::scene::{class_ious, run_scene, write_scene_map, SceneOptions};

/// Arguments of `lidar2map map`.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// The student model (`.onnx` exported by `lidar2map export`).
    #[arg(long)]
    pub model: PathBuf,
    /// The dataset: a nuScenes root (tables in <DATA>/v1.0-*/), an Argoverse 2 log folder, or
    /// a folder of AV2 logs (<split>/<log_id>/); detected from the layout.
    #[arg(long)]
    pub data: PathBuf,
    /// nuScenes table folder name; by default the only `v1.0-*` folder in <DATA>.
    #[arg(long)]
    pub version: Option<String>,
    /// The scene to map (nuScenes `scene.name`, AV2 log id); optional when <DATA> holds one.
    #[arg(long)]
    pub scene: Option<String>,
    /// Output folder: `map/` (tiles), `global_map.png`, `global_vs_truth.png`, `metrics.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write per-keyframe label PNGs and pictures into <OUT>/frames/.
    #[arg(long)]
    pub frames: bool,
    /// Log-odds storage of the global map: f16 or f32.
    #[arg(long, default_value = "f16")]
    pub storage: String,
    /// Log-odds clamping bounds of the global map, `MIN,MAX` (default: the SDK's, -2,3.5).
    #[arg(long, allow_hyphen_values = true)]
    pub clamp: Option<String>,
    /// Integrate only local-map cells within this distance of the ego, metres (0: the whole
    /// local map). The student's far cells are its weakest: on the synthetic validation scene
    /// 15 m gave a fused mIoU of 65.0 % against 49.1 % with the whole 60 m x 30 m map.
    #[arg(long, default_value_t = DEFAULT_MAX_RANGE_M)]
    pub max_range: f64,
    /// Intra-op threads of ONNX Runtime.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Execution provider: cpu, cuda or tensorrt (falls back to cpu when unavailable).
    #[arg(long, default_value = "cpu")]
    pub provider: String,
}

/// The default range of the local-map cells fused into the global map, metres.
pub const DEFAULT_MAX_RANGE_M: f64 = 15.0;

/// Parses `f16` / `f32`.
pub fn parse_storage(text: &str) -> Result<Storage> {
    match text {
        "f16" => Ok(Storage::F16),
        "f32" => Ok(Storage::F32),
        other => Err(Error::InvalidArgument(format!("--storage: expected f16 or f32, found `{other}`"))),
    }
}

/// Parses `MIN,MAX`.
fn parse_clamp(text: &str) -> Result<(f32, f32)> {
    let bad = || Error::InvalidArgument(format!("--clamp: expected MIN,MAX (e.g. -2,3.5), found `{text}`"));
    let (a, b) = text.split_once(',').ok_or_else(bad)?;
    Ok((a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?))
}

/// Runs `lidar2map map`.
pub fn run(args: &MapArgs) -> Result<()> {
    let storage = parse_storage(&args.storage)?;
    let mut dataset = Dataset::open(&args.data, args.version.as_deref())?;
    let scene = dataset.resolve_scene(args.scene.as_deref())?;
    let mut builder = Engine::builder(&args.model)
        .with_provider(Provider::parse(&args.provider)?)
        .with_provider_fallback(true);
    if let Some(n) = args.threads {
        builder = builder.with_threads(n);
    }
    let engine = builder.commit()?;
    dataset.set_sweeps_per_frame(engine.meta().sweeps.sweeps as usize);
    let options = SceneOptions {
        frames_dir: args.frames.then(|| args.out.join("frames")),
        progress: true,
        storage: Some(storage),
        clamp: args.clamp.as_deref().map(parse_clamp).transpose()?,
        max_range_m: (args.max_range > 0.0).then_some(args.max_range),
    };
    let mut result = run_scene(&engine, &dataset, &scene, &options)?;
    write_scene_map(&mut result, &scene, &args.out)?;
    let classes = &engine.meta().classes;
    let metrics = serde_json::json!({
        "model": args.model.display().to_string(),
        "data": args.data.display().to_string(),
        "dataset": dataset.describe(),
        "scene": scene,
        "classes": classes,
        "keyframes": result.frames.len(),
        "single_frame": result.single_frame,
        "mean_frame_miou": result.mean_frame_miou,
        "fused": result.fused,
        "engine_fps": result.engine_fps,
        "fuse_fps": result.fuse_fps,
        "frames": result.frames,
    });
    let text =
        serde_json::to_string_pretty(&metrics).map_err(|e| Error::Internal(format!("metrics JSON: {e}")))?;
    write_atomic(&args.out.join("metrics.json"), text.as_bytes())?;
    println!(
        "{}: {} keyframes at {:.1} FPS (engine), fused into {} tiles",
        scene,
        result.frames.len(),
        result.engine_fps,
        result.map.tile_count()
    );
    println!(
        "  single-frame mIoU {:.1} % ({})",
        100.0 * result.single_frame.miou,
        class_ious(classes, &result.single_frame)
    );
    println!("  fused mIoU {:.1} % ({})", 100.0 * result.fused.miou, class_ious(classes, &result.fused));
    println!("  wrote {}/{{map/, global_map.png, global_vs_truth.png, metrics.json}}", args.out.display());
    Ok(())
}
