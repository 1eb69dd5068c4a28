//! The nuScenes tables (`v1.0-*/*.json`): record types with the devkit's field names, and
//! writing them. Timestamps are microseconds; rotations are quaternions (w, x, y, z);
//! translations metres; box sizes (width, length, height).

use std::path::Path;

use serde::Serialize;

use lidar2map::pose::Pose;
use lidar2map::{Error, Result};

/// `sensor`.
#[derive(Clone, Debug, Serialize)]
pub struct SensorRec {
    /// Token.
    pub token: String,
    /// Channel, e.g. `LIDAR_TOP`.
    pub channel: String,
    /// `lidar` or `camera`.
    pub modality: String,
}

/// `calibrated_sensor` (`ego_from_sensor`).
#[derive(Clone, Debug, Serialize)]
pub struct CalibratedSensorRec {
    /// Token.
    pub token: String,
    /// The sensor.
    pub sensor_token: String,
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation (w, x, y, z).
    pub rotation: [f64; 4],
    /// Intrinsics (3 x 3) for cameras, empty for the LiDAR.
    pub camera_intrinsic: Vec<[f64; 3]>,
}

/// `ego_pose` (`world_from_ego`).
#[derive(Clone, Debug, Serialize)]
pub struct EgoPoseRec {
    /// Token (the same as its sample_data's, as in nuScenes).
    pub token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// Rotation (w, x, y, z).
    pub rotation: [f64; 4],
    /// Translation, metres.
    pub translation: [f64; 3],
}

/// `log`.
#[derive(Clone, Debug, Serialize)]
pub struct LogRec {
    /// Token.
    pub token: String,
    /// Log file name.
    pub logfile: String,
    /// Vehicle name.
    pub vehicle: String,
    /// Date, `YYYY-MM-DD`.
    pub date_captured: String,
    /// Location (the map name).
    pub location: String,
}

/// `map` (the basic semantic-prior raster of a location).
#[derive(Clone, Debug, Serialize)]
pub struct MapRec {
    /// Token.
    pub token: String,
    /// The logs recorded there.
    pub log_tokens: Vec<String>,
    /// `semantic_prior`.
    pub category: String,
    /// `maps/<token>.png`.
    pub filename: String,
}

/// `scene`.
#[derive(Clone, Debug, Serialize)]
pub struct SceneRec {
    /// Token.
    pub token: String,
    /// Its log.
    pub log_token: String,
    /// Keyframes.
    pub nbr_samples: usize,
    /// First keyframe.
    pub first_sample_token: String,
    /// Last keyframe.
    pub last_sample_token: String,
    /// `scene-0001`, ...
    pub name: String,
    /// Free text.
    pub description: String,
}

/// `sample` (a keyframe).
#[derive(Clone, Debug, Serialize)]
pub struct SampleRec {
    /// Token.
    pub token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// Previous keyframe or "".
    pub prev: String,
    /// Next keyframe or "".
    pub next: String,
    /// Its scene.
    pub scene_token: String,
}

/// `sample_data` (one file of one sensor).
#[derive(Clone, Debug, Serialize)]
pub struct SampleDataRec {
    /// Token.
    pub token: String,
    /// The keyframe it belongs to (for sweeps: the next keyframe).
    pub sample_token: String,
    /// Its ego pose.
    pub ego_pose_token: String,
    /// Its calibration.
    pub calibrated_sensor_token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// `pcd` or `jpg`.
    pub fileformat: String,
    /// Whether it is the keyframe's data.
    pub is_key_frame: bool,
    /// Image height (0 for the LiDAR).
    pub height: u32,
    /// Image width (0 for the LiDAR).
    pub width: u32,
    /// Path relative to the dataset root.
    pub filename: String,
    /// Previous record of the same sensor or "".
    pub prev: String,
    /// Next record of the same sensor or "".
    pub next: String,
}

/// `sample_annotation` (one box in one keyframe).
#[derive(Clone, Debug, Serialize)]
pub struct SampleAnnotationRec {
    /// Token.
    pub token: String,
    /// Its keyframe.
    pub sample_token: String,
    /// Its object track.
    pub instance_token: String,
    /// Visibility level token ("1".."4").
    pub visibility_token: String,
    /// Attributes.
    pub attribute_tokens: Vec<String>,
    /// Box centre (world frame), metres.
    pub translation: [f64; 3],
    /// Width, length, height, metres.
    pub size: [f64; 3],
    /// Box rotation (w, x, y, z).
    pub rotation: [f64; 4],
    /// Previous annotation of the instance or "".
    pub prev: String,
    /// Next annotation of the instance or "".
    pub next: String,
    /// LiDAR points inside the box in the keyframe sweep.
    pub num_lidar_pts: usize,
    /// Radar points (no radar here): 0.
    pub num_radar_pts: usize,
}

/// `instance` (an object track within a scene).
#[derive(Clone, Debug, Serialize)]
pub struct InstanceRec {
    /// Token.
    pub token: String,
    /// Its category.
    pub category_token: String,
    /// Annotations.
    pub nbr_annotations: usize,
    /// First annotation.
    pub first_annotation_token: String,
    /// Last annotation.
    pub last_annotation_token: String,
}

/// `category` and `attribute` (token, name, description).
#[derive(Clone, Debug, Serialize)]
pub struct NamedRec {
    /// Token.
    pub token: String,
    /// Name, e.g. `vehicle.car`.
    pub name: String,
    /// Description.
    pub description: String,
}

/// `visibility`.
#[derive(Clone, Debug, Serialize)]
pub struct VisibilityRec {
    /// Description.
    pub description: String,
    /// Token ("1".."4").
    pub token: String,
    /// Level, e.g. `v0-40`.
    pub level: String,
}

/// All tables of a dataset.
#[derive(Clone, Debug, Default)]
pub struct Tables {
    /// `attribute`.
    pub attribute: Vec<NamedRec>,
    /// `calibrated_sensor`.
    pub calibrated_sensor: Vec<CalibratedSensorRec>,
    /// `category`.
    pub category: Vec<NamedRec>,
    /// `ego_pose`.
    pub ego_pose: Vec<EgoPoseRec>,
    /// `instance`.
    pub instance: Vec<InstanceRec>,
    /// `log`.
    pub log: Vec<LogRec>,
    /// `map`.
    pub map: Vec<MapRec>,
    /// `sample`.
    pub sample: Vec<SampleRec>,
    /// `sample_annotation`.
    pub sample_annotation: Vec<SampleAnnotationRec>,
    /// `sample_data`.
    pub sample_data: Vec<SampleDataRec>,
    /// `scene`.
    pub scene: Vec<SceneRec>,
    /// `sensor`.
    pub sensor: Vec<SensorRec>,
    /// `visibility`.
    pub visibility: Vec<VisibilityRec>,
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value)
        .map_err(|e| Error::Internal(format!("{}: JSON: {e}", path.display())))?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

impl Tables {
    /// Writes every table into `table_dir` (`<root>/v1.0-<name>`).
    pub fn write(&self, table_dir: &Path) -> Result<()> {
        std::fs::create_dir_all(table_dir).map_err(|e| Error::io(table_dir, e))?;
        let p = |name: &str| table_dir.join(format!("{name}.json"));
        write_json(&p("attribute"), &self.attribute)?;
        write_json(&p("calibrated_sensor"), &self.calibrated_sensor)?;
        write_json(&p("category"), &self.category)?;
        write_json(&p("ego_pose"), &self.ego_pose)?;
        write_json(&p("instance"), &self.instance)?;
        write_json(&p("log"), &self.log)?;
        write_json(&p("map"), &self.map)?;
        write_json(&p("sample"), &self.sample)?;
        write_json(&p("sample_annotation"), &self.sample_annotation)?;
        write_json(&p("sample_data"), &self.sample_data)?;
        write_json(&p("scene"), &self.scene)?;
        write_json(&p("sensor"), &self.sensor)?;
        write_json(&p("visibility"), &self.visibility)?;
        Ok(())
    }
}

/// A pose as nuScenes' (translation, rotation (w, x, y, z)), rounded to 1e-9.
pub fn pose_fields(pose: &Pose) -> ([f64; 3], [f64; 4]) {
    let r = |v: f64| (v * 1e9).round() / 1e9;
    let t = pose.translation_m();
    let q = pose.0.rotation.quaternion();
    ([r(t[0]), r(t[1]), r(t[2])], [r(q.w), r(q.i), r(q.j), r(q.k)])
}
