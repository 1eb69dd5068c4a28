//! `lidar2map eval`: a student model over every frame of a dataset's scenes (nuScenes
//! keyframes, Argoverse 2 sweeps), scored against the map ground truth rasterised as in
//! training: per-class IoU and mIoU per scene and pooled over the scenes (intersections and
//! unions summed over all frames).

use std::path::PathBuf;

use clap::Args;
use lidar2map::engine::{Engine, Provider};
use lidar2map::metrics::{IouAccumulator, IouReport};
use lidar2map::{Error, Result};
use lidar2map_export::data::source::Dataset;

use crate::scene::{run_scene, SceneOptions};

/// Arguments of `lidar2map eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The student model (`.onnx` exported by `lidar2map export`).
    #[arg(long)]
    pub model: PathBuf,
    /// The dataset: a nuScenes root (tables in <DATA>/v1.0-*/), an Argoverse 2 log folder, or
    /// a folder of AV2 logs (<split>/<log_id>/); detected from the layout.
    #[arg(long)]
    pub data: PathBuf,
    /// Scenes to evaluate, comma-separated (nuScenes scene names, AV2 log ids); default all.
    #[arg(long, value_delimiter = ',')]
    pub scenes: Option<Vec<String>>,
    /// nuScenes table folder name; by default the only `v1.0-*` folder in <DATA>.
    #[arg(long)]
    pub version: Option<String>,
    /// Print one JSON object on standard output instead of the table (IoU as fractions).
    #[arg(long)]
    pub json: bool,
    /// Write per-frame label PNGs (`NNN.pred.png`, `NNN.truth.png`) and pictures (`NNN.png`)
    /// into <FRAMES>/<scene>/.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Intra-op threads of ONNX Runtime.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Execution provider: cpu, cuda or tensorrt (falls back to cpu when unavailable).
    #[arg(long, default_value = "cpu")]
    pub provider: String,
}

/// One scene's (or the pool's) scores.
#[derive(Debug)]
struct Scored {
    name: String,
    frames: usize,
    report: IouReport,
}

/// `{class: iou | null}` over the foreground classes.
fn iou_object(classes: &[String], report: &IouReport) -> serde_json::Value {
    let map: serde_json::Map<String, serde_json::Value> = classes
        .iter()
        .zip(&report.iou)
        .skip(1)
        .map(|(name, iou)| (name.clone(), iou.map_or(serde_json::Value::Null, serde_json::Value::from)))
        .collect();
    serde_json::Value::Object(map)
}

fn scored_json(classes: &[String], s: &Scored, key: &str) -> serde_json::Value {
    let mut object = serde_json::Map::new();
    object.insert(key.to_string(), serde_json::Value::from(s.name.clone()));
    object.insert("frames".into(), serde_json::Value::from(s.frames));
    object.insert("iou".into(), iou_object(classes, &s.report));
    object.insert("miou".into(), serde_json::Value::from(s.report.miou));
    serde_json::Value::Object(object)
}

fn print_table(classes: &[String], rows: &[Scored], pooled: &Scored) {
    let width = rows.iter().map(|r| r.name.len()).chain([6]).max().unwrap_or(6);
    let mut header = format!("{:<width$} {:>7}", "scene", "frames");
    for c in classes.iter().skip(1) {
        header.push_str(&format!(" {c:>12}"));
    }
    header.push_str(&format!(" {:>7}", "mIoU"));
    println!("{header}");
    for r in rows.iter().chain([pooled]) {
        let mut line = format!("{:<width$} {:>7}", r.name, r.frames);
        for iou in r.report.iou.iter().skip(1) {
            match iou {
                Some(v) => line.push_str(&format!(" {:>12.1}", 100.0 * v)),
                None => line.push_str(&format!(" {:>12}", "n/a")),
            }
        }
        line.push_str(&format!(" {:>7.1}", 100.0 * r.report.miou));
        println!("{line}");
    }
    println!("IoU in %, intersections and unions summed over the frames; n/a: class in neither");
}

/// Runs `lidar2map eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let mut dataset = Dataset::open(&args.data, args.version.as_deref())?;
    let scenes = dataset.select_scenes(args.scenes.as_deref())?;
    if scenes.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "eval: {} ({}) has no scene",
            args.data.display(),
            dataset.describe()
        )));
    }
    let mut builder = Engine::builder(&args.model)
        .with_provider(Provider::parse(&args.provider)?)
        .with_provider_fallback(true);
    if let Some(n) = args.threads {
        builder = builder.with_threads(n);
    }
    let engine = builder.commit()?;
    dataset.set_sweeps_per_frame(engine.meta().sweeps.sweeps as usize);
    let classes = engine.meta().classes.clone();
    let mut pooled = IouAccumulator::new(classes.len());
    let mut rows = Vec::with_capacity(scenes.len());
    let mut total_frames = 0;
    for scene in &scenes {
        let options = SceneOptions {
            frames_dir: args.frames.as_ref().map(|d| d.join(scene)),
            progress: !args.json,
            ..SceneOptions::default()
        };
        let result = run_scene(&engine, &dataset, scene, &options)?;
        pooled.merge(&result.single_frame_counts)?;
        total_frames += result.frames.len();
        rows.push(Scored { name: scene.clone(), frames: result.frames.len(), report: result.single_frame });
    }
    let pooled = Scored { name: "pooled".into(), frames: total_frames, report: pooled.report() };
    if args.json {
        let value = serde_json::json!({
            "model": args.model.display().to_string(),
            "data": args.data.display().to_string(),
            "dataset": dataset.describe(),
            "classes": classes,
            "scenes": rows.iter().map(|r| scored_json(&classes, r, "scene")).collect::<Vec<_>>(),
            "pooled": {
                "scenes": rows.len(),
                "frames": pooled.frames,
                "iou": iou_object(&classes, &pooled.report),
                "miou": pooled.report.miou,
            },
        });
        let text =
            serde_json::to_string_pretty(&value).map_err(|e| Error::Internal(format!("eval JSON: {e}")))?;
        println!("{text}");
    } else {
        println!("{} on {} ({})", args.model.display(), args.data.display(), dataset.describe());
        print_table(&classes, &rows, &pooled);
        if let Some(dir) = &args.frames {
            println!("wrote frame pictures and label PNGs into {}/<scene>/", dir.display());
        }
    }
    Ok(())
}
