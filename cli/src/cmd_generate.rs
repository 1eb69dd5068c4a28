//! `lidar2map generate`: writes a synthetic nuScenes-layout dataset.

use std::path::PathBuf;

use lidar2map::{Error, Result};
use lidar2map_export::data::synth::lidar::SensorModel;
use lidar2map_export::data::synth::material::PaintMix;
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
    /// Scene length in seconds (keyframes at 2 Hz, sweeps at the LiDAR's 20 or 10 Hz).
    #[arg(long, default_value_t = 20.0)]
    duration: f64,
    /// Camera image size, WIDTHxHEIGHT.
    #[arg(long, default_value = "704x256", value_parser = parse_size)]
    image_size: (u32, u32),
    /// Towns (nuScenes map locations) to spread the scenes over, 1..=4.
    #[arg(long, default_value_t = 2)]
    towns: usize,
    /// Hold the last town out of training: all its scenes go to validation and no training
    /// scene visits it (the split names it in `splits.json`'s `held_out_towns`).
    #[arg(long)]
    held_out_town: bool,
    /// Moving vehicles per scene besides the ego.
    #[arg(long, default_value_t = 24)]
    traffic: usize,
    /// Pedestrians per scene.
    #[arg(long, default_value_t = 30)]
    pedestrians: usize,
    /// Also write a PNG of one keyframe (LiDAR from above + the first camera) to this path.
    #[arg(long)]
    preview: Option<PathBuf>,
    /// Domain randomisation of the LiDAR: `on` (each scene draws a model from --sensors, its
    /// rotation rate, a mounting height of 1.6..2.1 m, noise and an intensity response, from
    /// the seed) or `off` (every scene: nuScenes' HDL-32E, 1.84 m, 20 Hz, nominal response).
    #[arg(long, default_value = "on", value_parser = parse_on_off, action = clap::ArgAction::Set)]
    sensor_randomisation: bool,
    /// LiDAR models scenes draw from when randomising, comma-separated: hdl32 (nuScenes HDL-32E),
    /// av2 (Argoverse 2, 2 x VLP-32C), hdl64 (KITTI HDL-64E), os128 (Ouster OS1-128),
    /// pandar128 (Hesai Pandar128).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "hdl32,av2,hdl64,os128,pandar128",
        value_parser = SensorModel::parse
    )]
    sensors: Vec<SensorModel>,
    /// Weights of the paint states each marking draws from (its LiDAR reflectivity; the camera
    /// colour stays): `new=W,worn=W,faded=W,wet=W` (missing states weigh 0), or one state name,
    /// e.g. `new` for bright paint everywhere.
    #[arg(long, default_value = "new=0.35,worn=0.3,faded=0.25,wet=0.1", value_parser = PaintMix::parse)]
    paint_states: PaintMix,
    /// Road crowns: `on` (each carriageway falls from its middle to its curbs by a cross slope
    /// of 1-3 %, as real roads do) or `off` (flat roads at height 0).
    #[arg(long, default_value = "on", value_parser = parse_on_off, action = clap::ArgAction::Set)]
    road_crowns: bool,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
}

fn parse_on_off(s: &str) -> std::result::Result<bool, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "on" | "true" | "yes" | "1" => Ok(true),
        "off" | "false" | "no" | "0" => Ok(false),
        _ => Err(format!("expected on or off, found {s:?}")),
    }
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
        held_out_town: args.held_out_town,
        traffic: args.traffic,
        pedestrians: args.pedestrians,
        progress: !args.quiet,
        preview: args.preview.clone(),
        sensor_randomisation: args.sensor_randomisation,
        sensors: args.sensors.clone(),
        paint_mix: args.paint_states,
        road_crowns: args.road_crowns,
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
        "lidar_points_per_sweep": (report.lidar_points as f64 / report.sweeps.max(1) as f64).round(),
        "scene_sensors": report.scene_sensors,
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
