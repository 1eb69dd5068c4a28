//! `lidar2map demo`: the whole product in one command, each stage cached.
//!
//! 1. **data**: a synthetic nuScenes-format dataset (training and validation scenes, one camera);
//! 2. **train**: the `cpu_demo` student with the camera teacher and both distillation losses;
//! 3. **export**: `student.fp32.onnx` and `student.fp16.onnx`;
//! 4. **evaluate**: the SDK with each model over the validation scenes (FP16 pictures and label
//!    PNGs per keyframe) and the FP16 local maps of the first validation scene fused into a
//!    global map; `metrics.json`.
//!
//! Output folder: `data/`, `train/`, `model/`, `frames/<scene>/`, `map/`, `global_map.png`,
//! `global_vs_truth.png`, `metrics.json`. A stage reruns when its output is deleted or its inputs
//! change, and so do the stages after it ([`crate::stage`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use lidar2map::engine::Engine;
use lidar2map::global_map::Storage;
use lidar2map::metrics::IouAccumulator;
use lidar2map::{Error, Result};
use lidar2map_export::data::nuscenes::NuScenesDataset;
use lidar2map_export::data::source::Dataset;
use lidar2map_export::data::split::{held_out_towns, split_scenes};
use lidar2map_export::data::synth::{generate, GenerateConfig};
use lidar2map_export::onnx::int8::Int8Options;
use lidar2map_export::onnx::{write_atomic, DEFAULT_CALIBRATION_FRAMES};
use lidar2map_export::train::{prepare_dataset, train, DatasetRecord, RunOptions, TrainConfig};

use crate::cmd_export::{export_run, write_int8, Int8Request};
use crate::cmd_map::DEFAULT_MAX_RANGE_M;
use crate::scene::{class_ious, run_scene, write_scene_map, SceneOptions};
use crate::stage::{Stage, Stamp};

/// The table folder the demo's dataset uses.
const VERSION: &str = "v1.0-synth";

/// Arguments of `lidar2map demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder (created; stages already there are reused).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Scenes to generate, spread over the towns in turn: every scene of the last town is
    /// held out for validation (no training scene visits it), and every fifth scene of the
    /// others as well.
    #[arg(long, default_value_t = 12)]
    pub scenes: usize,
    /// Towns (map locations) the scenes are spread over, 2..=4; the last one is held out.
    #[arg(long, default_value_t = 3)]
    pub towns: usize,
    /// Scene length, seconds (keyframes at 2 Hz).
    #[arg(long, default_value_t = 20.0)]
    pub duration: f64,
    /// Camera image size, WIDTHxHEIGHT (the teacher's input size of `cpu_demo`).
    #[arg(long, default_value = "176x64")]
    pub image_size: String,
    /// Seed of the dataset and of the training.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training budget in steps (default: the `cpu_demo` preset's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Intra-op threads of ONNX Runtime in the evaluation.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// One line of the final table.
struct Row {
    stage: &'static str,
    cached: bool,
    seconds: f64,
    result: String,
}

fn parse_size(text: &str) -> Result<(u32, u32)> {
    let bad = || Error::InvalidArgument(format!("--image-size: expected WIDTHxHEIGHT, found `{text}`"));
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    Ok((w.trim().parse().map_err(|_| bad())?, h.trim().parse().map_err(|_| bad())?))
}

fn remove_dir(dir: &Path) -> Result<()> {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(dir, e)),
    }
}

fn json_text<T: serde::Serialize>(value: &T) -> Result<String> {
    serde_json::to_string_pretty(value).map_err(|e| Error::Internal(format!("JSON: {e}")))
}

/// Stage 1: the dataset.
fn stage_data(args: &DemoArgs, out: &Path, rows: &mut Vec<Row>) -> Result<Stamp> {
    let dir = out.join("data");
    let stage = Stage::new("data", dir.join("stage.json"));
    let image_size = parse_size(&args.image_size)?;
    let config = GenerateConfig {
        out_dir: dir.clone(),
        scenes: args.scenes,
        seed: args.seed,
        cameras: 1,
        version: VERSION.into(),
        scene_duration_s: args.duration,
        image_size,
        towns: args.towns,
        held_out_town: true,
        progress: true,
        ..GenerateConfig::default()
    };
    let inputs = serde_json::json!({
        "generator": env!("CARGO_PKG_VERSION"),
        "world_revision": lidar2map_export::data::synth::config::WORLD_REVISION,
        "scenes": config.scenes,
        "seed": config.seed,
        "cameras": config.cameras,
        "duration_s": config.scene_duration_s,
        "image_size": [image_size.0, image_size.1],
        "towns": config.towns,
        "held_out_town": config.held_out_town,
        "traffic": config.traffic,
        "pedestrians": config.pedestrians,
        // The world's shape: a change of the generator's randomisation regenerates the data.
        "sensor_randomisation": config.sensor_randomisation,
        "sensors": format!("{:?}", config.sensors),
        "paint_mix": format!("{:?}", config.paint_mix),
        "road_crowns": config.road_crowns,
    });
    if let Some(stamp) = stage.fresh(&inputs) {
        rows.push(Row {
            stage: "data",
            cached: true,
            seconds: stamp.seconds,
            result: summary_of_data(&dir)?,
        });
        return Ok(stamp);
    }
    println!(
        "[1/4] data: generating {} scenes of {} s over {} towns, the last held out (1 camera at {})",
        args.scenes, args.duration, args.towns, args.image_size
    );
    let t = Instant::now();
    remove_dir(&dir)?;
    let report = generate(&config)?;
    let stamp = stage.complete(&inputs, &[VERSION, "splits.json"], t.elapsed().as_secs_f64())?;
    let result = summary_of_data(&dir)?;
    println!("      {result} ({} keyframes written in {:.0} s)", report.keyframes, stamp.seconds);
    rows.push(Row { stage: "data", cached: false, seconds: stamp.seconds, result });
    Ok(stamp)
}

fn summary_of_data(dir: &Path) -> Result<String> {
    let dataset = NuScenesDataset::open(dir, VERSION)?;
    let scenes = dataset.scene_names();
    let split = split_scenes(dir, &scenes, 0.2)?;
    let held_out = held_out_towns(dir)?;
    let towns =
        if held_out.is_empty() { String::new() } else { format!(" (held-out town {})", held_out.join(", ")) };
    Ok(format!("{} training and {} validation scenes{towns}", split.train.len(), split.val.len()))
}

/// Stage 2: training (resumed from its last checkpoint when interrupted).
fn stage_train(args: &DemoArgs, out: &Path, data: &Stamp, rows: &mut Vec<Row>) -> Result<Stamp> {
    let dir = out.join("train");
    let stage = Stage::new("train", dir.join("stage.json"));
    let mut config = TrainConfig::cpu_demo().with_seed(666 + args.seed);
    if let Some(steps) = args.steps {
        config.steps = steps;
        config.val_every = config.val_every.min(steps.max(1));
    }
    let inputs =
        serde_json::json!({ "config": serde_json::to_value(&config).unwrap_or_default(), "data": data.id });
    let summary = |dir: &Path| -> Result<String> {
        let text = std::fs::read_to_string(dir.join("metrics.json"))
            .map_err(|e| Error::io(dir.join("metrics.json"), e))?;
        let validations: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::format(dir.join("metrics.json"), e.to_string()))?;
        let last = validations.as_array().and_then(|v| v.last()).cloned().unwrap_or_default();
        Ok(format!(
            "{} steps; Burn validation mIoU {:.1} %",
            last["step"],
            100.0 * last["report"]["miou"].as_f64().unwrap_or(0.0)
        ))
    };
    if let Some(stamp) = stage.fresh(&inputs) {
        rows.push(Row { stage: "train", cached: true, seconds: stamp.seconds, result: summary(&dir)? });
        return Ok(stamp);
    }
    let t = Instant::now();
    // An interrupted run of the same inputs is resumed; anything else starts over.
    let inputs_file = dir.join("stage.inputs.json");
    let inputs_text = inputs.to_string();
    let resume = std::fs::read_to_string(&inputs_file).is_ok_and(|s| s == inputs_text)
        && dir.join("checkpoints").is_dir();
    if !resume {
        remove_dir(&dir)?;
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        write_atomic(&inputs_file, inputs_text.as_bytes())?;
    }
    println!(
        "[2/4] train: cpu_demo student + 1-camera teacher, feature and logit distillation, {} steps{}",
        config.steps,
        if resume { " (resuming)" } else { "" }
    );
    let set = prepare_dataset(
        &mut Dataset::open(&out.join("data"), Some(VERSION))?,
        &config,
        &dir.join("prepared"),
    )?;
    DatasetRecord { data: out.join("data"), version: VERSION.into(), cache: dir.join("prepared") }
        .write(&dir)?;
    let options = RunOptions {
        run_dir: dir.clone(),
        resume,
        steps: None,
        stop_after: None,
        progress: true,
        devices: Default::default(),
    };
    train(&config, &set, &options)?;
    let stamp = stage.complete(
        &inputs,
        &["train.config.json", "metrics.json", "loss.png", "miou.png", "checkpoints"],
        t.elapsed().as_secs_f64(),
    )?;
    let result = summary(&dir)?;
    println!("      {result} ({:.0} s)", stamp.seconds);
    rows.push(Row { stage: "train", cached: false, seconds: stamp.seconds, result });
    Ok(stamp)
}

/// Stage 3: ONNX export.
fn stage_export(out: &Path, trained: &Stamp, rows: &mut Vec<Row>) -> Result<Stamp> {
    let dir = out.join("model");
    let stage = Stage::new("export", dir.join("stage.json"));
    let inputs = serde_json::json!({ "train": trained.id });
    let outputs = ["student.fp32.onnx", "student.fp16.onnx", "student.int8.onnx"];
    let sizes = |dir: &Path| {
        outputs
            .iter()
            .map(|o| {
                format!("{o} {} KiB", std::fs::metadata(dir.join(o)).map(|m| m.len() / 1024).unwrap_or(0))
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(stamp) = stage.fresh(&inputs) {
        rows.push(Row { stage: "export", cached: true, seconds: stamp.seconds, result: sizes(&dir) });
        return Ok(stamp);
    }
    println!("[3/4] export: FP32, FP16 and INT8 ONNX (INT8 calibrated on the training frames)");
    let t = Instant::now();
    remove_dir(&dir)?;
    let run_dir = out.join("train");
    let (exported, train_config) = export_run(&run_dir, &dir)?;
    let request = Int8Request {
        calibration: None,
        frames: DEFAULT_CALIBRATION_FRAMES,
        options: Int8Options { progress: true, ..Default::default() },
    };
    let record = request.calibration_data(Some(&run_dir), &dir)?;
    write_int8(&exported, &train_config, &record, &request)?;
    let stamp = stage.complete(&inputs, &outputs, t.elapsed().as_secs_f64())?;
    rows.push(Row { stage: "export", cached: false, seconds: stamp.seconds, result: sizes(&dir) });
    Ok(stamp)
}

/// Stage 4: the SDK over the validation scenes, the global map, `metrics.json`.
fn stage_evaluate(
    args: &DemoArgs,
    out: &Path,
    data: &Stamp,
    model: &Stamp,
    rows: &mut Vec<Row>,
) -> Result<Stamp> {
    let stage = Stage::new("evaluate", out.join("evaluate.stage.json"));
    let inputs = serde_json::json!({ "data": data.id, "model": model.id, "threads": args.threads });
    let outputs = ["metrics.json", "global_map.png", "global_vs_truth.png", "map", "frames"];
    let summary = |out: &Path| -> Result<String> {
        let path = out.join("metrics.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let m: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::format(&path, e.to_string()))?;
        Ok(format!(
            "mIoU FP16 {:.1} %, FP32 {:.1} %, INT8 {:.1} %, fused {:.1} %; {:.0} FPS (FP16)",
            100.0 * m["student_fp16"]["miou"].as_f64().unwrap_or(0.0),
            100.0 * m["student_fp32"]["miou"].as_f64().unwrap_or(0.0),
            100.0 * m["student_int8"]["miou"].as_f64().unwrap_or(0.0),
            100.0 * m["global_map"]["fused"]["miou"].as_f64().unwrap_or(0.0),
            m["fps"]["fp16_engine"].as_f64().unwrap_or(0.0)
        ))
    };
    if let Some(stamp) = stage.fresh(&inputs) {
        rows.push(Row { stage: "evaluate", cached: true, seconds: stamp.seconds, result: summary(out)? });
        return Ok(stamp);
    }
    println!("[4/4] evaluate: the SDK (ONNX Runtime) over the validation scenes, global map");
    let t = Instant::now();
    stage.invalidate()?;
    for stale in ["frames", "map"] {
        remove_dir(&out.join(stale))?;
    }
    let data_dir = out.join("data");
    let dataset = Dataset::open(&data_dir, Some(VERSION))?;
    let split = split_scenes(&data_dir, &dataset.scene_names(), 0.2)?;
    let Some(map_scene) = split.val.first().cloned() else {
        return Err(Error::InvalidArgument(format!("{}: no validation scene", data_dir.display())));
    };
    let engine = |precision: &str| -> Result<Engine> {
        let mut b = Engine::builder(out.join("model").join(format!("student.{precision}.onnx")));
        if let Some(n) = args.threads {
            b = b.with_threads(n);
        }
        b.commit()
    };
    let (fp32, fp16, int8) = (engine("fp32")?, engine("fp16")?, engine("int8")?);
    let classes = fp16.meta().classes.clone();
    let mut pooled = [(); 3].map(|_| IouAccumulator::new(classes.len()));
    let mut fps = [0.0f64; 3];
    let mut frames_json = Vec::new();
    let mut fused = None;
    for scene in &split.val {
        let plain = SceneOptions {
            frames_dir: None,
            progress: true,
            storage: Some(Storage::F16),
            clamp: None,
            max_range_m: Some(DEFAULT_MAX_RANGE_M),
        };
        for (k, engine) in [(0, &fp32), (2, &int8)] {
            let r = run_scene(engine, &dataset, scene, &plain)?;
            pooled[k].merge(&r.single_frame_counts)?;
            fps[k] += r.engine_fps / split.val.len() as f64;
        }
        let frames_dir = out.join("frames").join(scene);
        let with_pictures = SceneOptions { frames_dir: Some(frames_dir.clone()), ..plain };
        let r16 = run_scene(&fp16, &dataset, scene, &with_pictures)?;
        pooled[1].merge(&r16.single_frame_counts)?;
        fps[1] += r16.engine_fps / split.val.len() as f64;
        for f in &r16.frames {
            let rel = |suffix: &str| format!("frames/{scene}/{:03}.{suffix}", f.index);
            frames_json.push(serde_json::json!({
                "scene": scene, "index": f.index, "token": f.token,
                "pred": rel("pred.png"), "truth": rel("truth.png"), "picture": rel("png"),
                "miou": f.iou.miou,
            }));
        }
        if *scene == map_scene {
            fused = Some(r16);
        }
    }
    let mut fused = fused.ok_or_else(|| Error::Internal("validation scene not mapped".into()))?;
    write_scene_map(&mut fused, &map_scene, out)?;
    let [r32, r16, r8] = pooled.map(|p| p.report());
    let train_metrics = std::fs::read_to_string(out.join("train").join("metrics.json")).unwrap_or_default();
    let burn_validation: serde_json::Value = serde_json::from_str::<serde_json::Value>(&train_metrics)
        .ok()
        .and_then(|v| v.as_array()?.last().cloned())
        .unwrap_or_default();
    let metrics = serde_json::json!({
        "classes": classes,
        "validation_scenes": split.val,
        "validation_keyframes": r16.frames,
        "student_fp32": r32,
        "student_fp16": r16,
        "student_int8": r8,
        "fp16_minus_fp32_miou": r16.miou - r32.miou,
        "int8_minus_fp32_miou": r8.miou - r32.miou,
        "burn_validation_at_end_of_training": burn_validation,
        "global_map": {
            "scene": map_scene,
            "keyframes": fused.frames.len(),
            "fused": fused.fused,
            "single_frame": fused.single_frame,
            "mean_frame_miou": fused.mean_frame_miou,
            "storage": "f16",
            "max_range_m": DEFAULT_MAX_RANGE_M,
            "tiles": fused.map.tile_count(),
        },
        "fps": {
            "fp32_engine": fps[0],
            "fp16_engine": fps[1],
            "int8_engine": fps[2],
            "fuse": fused.fuse_fps,
            "note": "engine = pillarization + ONNX Runtime + softmax/argmax per keyframe, this machine",
        },
        "label_pngs": {
            "layout": "8-bit greyscale, pixel value = class index; width = grid columns (x, rear to front), height = grid rows (y, right to left); row 0 = y_min",
            "frames": frames_json,
        },
    });
    write_atomic(&out.join("metrics.json"), json_text(&metrics)?.as_bytes())?;
    let stamp = stage.complete(&inputs, &outputs, t.elapsed().as_secs_f64())?;
    let result = summary(out)?;
    println!("      {result}");
    println!("      per class (FP16): {}", class_ious(&classes, &r16));
    rows.push(Row { stage: "evaluate", cached: false, seconds: stamp.seconds, result });
    Ok(stamp)
}

/// Runs `lidar2map demo`.
pub fn run(args: &DemoArgs) -> Result<()> {
    let out = &args.out;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let start = Instant::now();
    let mut rows = Vec::new();
    let data = stage_data(args, out, &mut rows)?;
    let trained = stage_train(args, out, &data, &mut rows)?;
    let model = stage_export(out, &trained, &mut rows)?;
    stage_evaluate(args, out, &data, &model, &mut rows)?;

    println!("\n{:<10} {:<8} {:>8}  result", "stage", "status", "seconds");
    for r in &rows {
        let status = if r.cached { "cached" } else { "ran" };
        println!("{:<10} {:<8} {:>8.1}  {}", r.stage, status, r.seconds, r.result);
    }
    println!(
        "total {:.1} s this run; outputs in {}: metrics.json, global_map.png, global_vs_truth.png, frames/, model/, train/loss.png",
        start.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}
