//! `lidar2map generate`: writes a synthetic nuScenes-layout dataset.

use std::path::PathBuf;

use lidar2map::{Error, Result};
use lidar2map_export::data::synth::{generate, GenerateConfig};

/// Options of `lidar2map generate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Dataset root to write (tables in <OUT>/<VERSION>/, files in samples/, sweeps/, maps/).
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long, default_value_t = 10)]
    scenes: usize,
    /// Seed: the same seed writes the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Cameras per keyframe, 0..=6 (1 = front, 2 = front + back, 6 = all nuScenes cameras).
    #[arg(long, default_value_t = 6)]
    cameras: usize,
    /// Name of the table folder.
    #[arg(long, default_value = "v1.0-synth")]
    version: String,
    /// Scene length in seconds (keyframes at 2 Hz, sweeps at 20 Hz).
    #[arg(long, default_value_t = 20.0)]
    duration: f64,
    /// Camera image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "704x256", value_parser = parse_size)]
    image_size: (u32, u32),
    /// Towns (nuScenes map locations) to spread the scenes over, 1..=4.
    #[arg(long, default_value_t = 2)]
    towns: usize,
    /// Moving vehicles per scene besides the ego.
    #[arg(long, default_value_t = 24)]
    traffic: usize,
    /// Pedestrians per scene.
    #[arg(long, default_value_t = 30)]
    pedestrians: usize,
    /// Also write a PNG of one keyframe (LiDAR from above + the first camera) to this path.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(|| format!("expected WIDTHxHEIGHT, found {s:?}"))?;
    let p = |v: &str| v.trim().parse::<u32>().map_err(|e| format!("{v:?} in {s:?}: {e}"));
    Ok((p(w)?, p(h)?))
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<()> {
    let cfg = GenerateConfig {
        out_dir: args.out.clone(),
        scenes: args.scenes,
        seed: args.seed,
        cameras: args.cameras,
        version: args.version.clone(),
        scene_duration_s: args.duration,
        image_size: args.image_size,
        towns: args.towns,
        traffic: args.traffic,
        pedestrians: args.pedestrians,
        progress: !args.quiet,
        preview: args.preview.clone(),
        ..GenerateConfig::default()
    };
    let report = generate(&cfg)?;
    let summary = serde_json::json!({
        "out": args.out,
        "version": args.version,
        "scenes": report.scenes,
        "keyframes": report.keyframes,
        "sweeps": report.sweeps,
        "images": report.images,
        "annotations": report.annotations,
        "lidar_rays": report.lidar_rays,
        "lidar_rays_per_s": report.lidar_rays_per_s().round(),
        "lidar_s_per_sweep": report.lidar_s / report.sweeps.max(1) as f64,
        "camera_rays": report.camera_rays,
        "camera_s_per_keyframe": report.camera_s_per_keyframe(),
        "total_s": report.total_s,
    });
    let text =
        serde_json::to_string_pretty(&summary).map_err(|e| Error::Internal(format!("summary: {e}")))?;
    println!("{text}");
    Ok(())
}
