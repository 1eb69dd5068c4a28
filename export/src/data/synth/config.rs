//! What to generate, and the report of what was generated.

use std::path::PathBuf;

use super::lidar::SensorModel;
use super::material::PaintMix;
use super::road_graph::DriveSide;
use lidar2map::{Error, Result};

/// The revision of the world the generator builds, raised whenever the same options start to
/// give a different world (so that cached datasets, e.g. the demo's, are made again): 2 =
/// crowned roads.
pub const WORLD_REVISION: u32 = 2;

/// The nuScenes map names a generated town can be written under (the devkit's `NuScenesMap`
/// accepts only these), with the side traffic drives on there.
pub const LOCATIONS: [(&str, DriveSide); 4] = [
    ("boston-seaport", DriveSide::Right),
    ("singapore-onenorth", DriveSide::Left),
    ("singapore-queenstown", DriveSide::Left),
    ("singapore-hollandvillage", DriveSide::Left),
];

/// Options of `lidar2map generate`.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateConfig {
    /// Dataset root to write (created if missing).
    pub out_dir: PathBuf,
    /// Number of scenes.
    pub scenes: usize,
    /// Seed: the same seed gives the same bytes.
    pub seed: u64,
    /// Cameras per keyframe (0..=6): front, back, front-left, front-right, back-left, back-right.
    pub cameras: usize,
    /// Name of the table folder, e.g. `v1.0-synth`.
    pub version: String,
    /// Scene length, seconds (keyframes at 2 Hz).
    pub scene_duration_s: f64,
    /// Camera image size (width, height), pixels.
    pub image_size: (u32, u32),
    /// Towns (map locations), 1..=4; scenes are spread over them in turn.
    pub towns: usize,
    /// Hold the last town out of training: all its scenes are validation and no training
    /// scene visits it (a generalisation test); the other towns' scenes split as without it
    /// (every fifth to validation). Needs 2 or more towns and scenes.
    pub held_out_town: bool,
    /// Intersections per row and column of each town.
    pub town_grid: (usize, usize),
    /// Moving vehicles per scene besides the ego.
    pub traffic: usize,
    /// Pedestrians per scene.
    pub pedestrians: usize,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
    /// Show progress bars.
    pub progress: bool,
    /// Also write a picture of one keyframe (LiDAR from above + first camera) here.
    pub preview: Option<PathBuf>,
    /// Domain randomisation of the LiDAR (default on): each scene draws, from its own seeded
    /// stream, a model from [`GenerateConfig::sensors`], its rotation rate, a mounting height of
    /// 1.6..2.1 m (written to LIDAR_TOP's `calibrated_sensor`), noise and an intensity response
    /// (see [`super::lidar`]). Off: every scene has nuScenes' HDL-32E at 1.84 m and 20 Hz with
    /// the nominal response, and `sensors` is not used.
    pub sensor_randomisation: bool,
    /// The LiDAR models scenes draw from when randomising (default: all five, equally likely).
    pub sensors: Vec<SensorModel>,
    /// The weights of the paint states (new / worn / faded / wet) each marking draws from
    /// (default 0.35 / 0.30 / 0.25 / 0.10; [`PaintMix::ALL_NEW`]: every marking bright, as before
    /// paint states). See [`super::material`].
    pub paint_mix: PaintMix,
    /// Crowned carriageways (default on): each road edge falls from its middle to its curbs by a
    /// cross slope of 1-3 %, drawn from the seed (see [`super::crown`]). Off: flat roads at
    /// height 0, as before crowns.
    pub road_crowns: bool,
}

impl Default for GenerateConfig {
    fn default() -> Self {
        GenerateConfig {
            out_dir: PathBuf::from("out/synth"),
            scenes: 10,
            seed: 0,
            cameras: 6,
            version: "v1.0-synth".into(),
            scene_duration_s: 20.0,
            image_size: (704, 256),
            towns: 2,
            held_out_town: false,
            town_grid: (5, 5),
            traffic: 24,
            pedestrians: 30,
            jpeg_quality: 90,
            progress: true,
            preview: None,
            sensor_randomisation: true,
            sensors: SensorModel::ALL.to_vec(),
            paint_mix: PaintMix::default(),
            road_crowns: true,
        }
    }
}

fn bad(what: String) -> Error {
    Error::InvalidArgument(what)
}

impl GenerateConfig {
    /// Checks the options, naming the one that is out of range.
    pub fn validate(&self) -> Result<()> {
        if !(1..=9999).contains(&self.scenes) {
            return Err(bad(format!("scenes: expected 1..=9999, found {}", self.scenes)));
        }
        if self.held_out_town && self.towns.min(self.scenes) < 2 {
            return Err(bad(format!(
                "held-out town: needs at least 2 towns and 2 scenes (one to hold out, one to train on), \
                 found {} towns and {} scenes",
                self.towns, self.scenes
            )));
        }
        if self.cameras > 6 {
            return Err(bad(format!("cameras: expected 0..=6, found {}", self.cameras)));
        }
        if !(1..=LOCATIONS.len()).contains(&self.towns) {
            return Err(bad(format!("towns: expected 1..=4, found {}", self.towns)));
        }
        if !(self.scene_duration_s.is_finite() && (0.5..=600.0).contains(&self.scene_duration_s)) {
            return Err(bad(format!(
                "scene duration: expected 0.5..=600 s, found {}",
                self.scene_duration_s
            )));
        }
        let (w, h) = self.image_size;
        if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
            return Err(bad(format!("image size: expected 16..=4096 pixels per side, found {w} x {h}")));
        }
        if self.town_grid.0 < 2 || self.town_grid.1 < 2 || self.town_grid.0 * self.town_grid.1 > 100 {
            return Err(bad(format!("town grid: expected 2..=10 per side, found {:?}", self.town_grid)));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(bad(format!("JPEG quality: expected 1..=100, found {}", self.jpeg_quality)));
        }
        if self.sensor_randomisation && self.sensors.is_empty() {
            return Err(bad("sensors: expected at least one LiDAR model when randomising".into()));
        }
        if !self.paint_mix.is_valid() {
            return Err(bad(format!(
                "paint states: expected non-negative weights, not all zero, found {:?}",
                self.paint_mix
            )));
        }
        let v = &self.version;
        if v.is_empty()
            || !v.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_'))
            || v.starts_with('.')
        {
            return Err(bad(format!("version: expected a folder name like v1.0-synth, found {v:?}")));
        }
        Ok(())
    }
}

/// What a run produced and how fast.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GenerateReport {
    /// Scenes written.
    pub scenes: usize,
    /// Keyframes (samples) written.
    pub keyframes: usize,
    /// LiDAR sweeps written (keyframes included).
    pub sweeps: usize,
    /// Camera images written.
    pub images: usize,
    /// Box annotations written.
    pub annotations: usize,
    /// LiDAR rays cast.
    pub lidar_rays: u64,
    /// LiDAR points written.
    pub lidar_points: u64,
    /// The LiDAR of each scene ([`super::lidar::LidarSpec::describe`]).
    pub scene_sensors: Vec<String>,
    /// Seconds spent casting LiDAR rays.
    pub lidar_s: f64,
    /// Camera rays cast.
    pub camera_rays: u64,
    /// Seconds spent rendering cameras (JPEG encoding excluded).
    pub camera_s: f64,
    /// Wall time of the whole run, seconds.
    pub total_s: f64,
}

impl GenerateReport {
    /// LiDAR rays per second.
    pub fn lidar_rays_per_s(&self) -> f64 {
        self.lidar_rays as f64 / self.lidar_s.max(1e-9)
    }

    /// Camera rendering seconds per keyframe.
    pub fn camera_s_per_keyframe(&self) -> f64 {
        self.camera_s / self.keyframes.max(1) as f64
    }
}
