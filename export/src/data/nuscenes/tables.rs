//! The nuScenes database tables (`v1.0-*/<table>.json`) with token indexes and checked
//! references.
//!
//! Only the fields the loader uses are read; other fields are ignored, so real nuScenes
//! (v1.0-mini, v1.0-trainval) and lidar2map's generated datasets load alike. Every reference
//! between tables is checked when the tables load: a dangling token is an [`Error::Format`]
//! naming the file, the record, the field and the token.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use lidar2map::{Error, Result};
use serde::de::DeserializeOwned;
use serde::Deserialize;

/// A record with a token.
pub trait Record: DeserializeOwned {
    /// The table's name (its file is `<name>.json`).
    const TABLE: &'static str;
    /// The record's token.
    fn token(&self) -> &str;
}

macro_rules! record {
    ($ty:ident, $table:literal) => {
        impl Record for $ty {
            const TABLE: &'static str = $table;
            fn token(&self) -> &str {
                &self.token
            }
        }
    };
}

/// `scene.json`: a 20 s drive.
#[derive(Clone, Debug, Deserialize)]
pub struct Scene {
    /// Token.
    pub token: String,
    /// Scene name (`scene-0061`), unique.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// The log the scene was cut from.
    pub log_token: String,
    /// Number of keyframes.
    #[serde(default)]
    pub nbr_samples: usize,
    /// First keyframe.
    pub first_sample_token: String,
    /// Last keyframe.
    pub last_sample_token: String,
}
record!(Scene, "scene");

/// `sample.json`: a keyframe (2 Hz).
#[derive(Clone, Debug, Deserialize)]
pub struct Sample {
    /// Token.
    pub token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// The scene.
    pub scene_token: String,
    /// Previous keyframe, or empty.
    #[serde(default)]
    pub prev: String,
    /// Next keyframe, or empty.
    #[serde(default)]
    pub next: String,
}
record!(Sample, "sample");

/// `sample_data.json`: one sensor reading (keyframe or sweep).
#[derive(Clone, Debug, Deserialize)]
pub struct SampleData {
    /// Token.
    pub token: String,
    /// The keyframe this reading belongs to (the nearest one for sweeps).
    pub sample_token: String,
    /// The ego pose at this reading's timestamp.
    pub ego_pose_token: String,
    /// The sensor's calibration.
    pub calibrated_sensor_token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// `pcd`, `jpg`, …
    #[serde(default)]
    pub fileformat: String,
    /// Whether this is the keyframe reading of its sample.
    pub is_key_frame: bool,
    /// Image height (0 for LiDAR).
    #[serde(default)]
    pub height: u32,
    /// Image width (0 for LiDAR).
    #[serde(default)]
    pub width: u32,
    /// Path relative to the data root.
    pub filename: String,
    /// Previous reading of the same sensor, or empty.
    #[serde(default)]
    pub prev: String,
    /// Next reading of the same sensor, or empty.
    #[serde(default)]
    pub next: String,
}
record!(SampleData, "sample_data");

/// `ego_pose.json`: `world_from_ego` at a timestamp.
#[derive(Clone, Debug, Deserialize)]
pub struct EgoPose {
    /// Token.
    pub token: String,
    /// Microseconds.
    pub timestamp: i64,
    /// Quaternion (w, x, y, z).
    pub rotation: [f64; 4],
    /// Metres.
    pub translation: [f64; 3],
}
record!(EgoPose, "ego_pose");

/// `calibrated_sensor.json`: `ego_from_sensor` and camera intrinsics.
#[derive(Clone, Debug, Deserialize)]
pub struct CalibratedSensor {
    /// Token.
    pub token: String,
    /// The sensor.
    pub sensor_token: String,
    /// Metres.
    pub translation: [f64; 3],
    /// Quaternion (w, x, y, z).
    pub rotation: [f64; 4],
    /// 3 x 3 intrinsics for cameras, empty otherwise.
    #[serde(default)]
    pub camera_intrinsic: Vec<Vec<f64>>,
}
record!(CalibratedSensor, "calibrated_sensor");

/// `sensor.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Sensor {
    /// Token.
    pub token: String,
    /// `LIDAR_TOP`, `CAM_FRONT`, …
    pub channel: String,
    /// `lidar`, `camera`, `radar`.
    pub modality: String,
}
record!(Sensor, "sensor");

/// `log.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Log {
    /// Token.
    pub token: String,
    /// Log file name.
    #[serde(default)]
    pub logfile: String,
    /// Vehicle name.
    #[serde(default)]
    pub vehicle: String,
    /// Capture date.
    #[serde(default)]
    pub date_captured: String,
    /// Map location (`singapore-onenorth`, …): names `maps/expansion/<location>.json`.
    pub location: String,
}
record!(Log, "log");

/// `map.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Map {
    /// Token.
    pub token: String,
    /// The logs recorded on this map.
    pub log_tokens: Vec<String>,
    /// Category (`semantic_prior`).
    #[serde(default)]
    pub category: String,
    /// The raster map file.
    #[serde(default)]
    pub filename: String,
}
record!(Map, "map");

/// `sample_annotation.json`: a 3D box in the world frame.
#[derive(Clone, Debug, Deserialize)]
pub struct SampleAnnotation {
    /// Token.
    pub token: String,
    /// The keyframe.
    pub sample_token: String,
    /// The tracked object.
    pub instance_token: String,
    /// Centre, metres, world frame.
    pub translation: [f64; 3],
    /// Width, length, height, metres.
    pub size: [f64; 3],
    /// Quaternion (w, x, y, z).
    pub rotation: [f64; 4],
    /// Previous annotation of the instance, or empty.
    #[serde(default)]
    pub prev: String,
    /// Next annotation of the instance, or empty.
    #[serde(default)]
    pub next: String,
    /// LiDAR points inside the box.
    #[serde(default)]
    pub num_lidar_pts: i64,
}
record!(SampleAnnotation, "sample_annotation");

/// `instance.json`: a tracked object.
#[derive(Clone, Debug, Deserialize)]
pub struct Instance {
    /// Token.
    pub token: String,
    /// Its category.
    pub category_token: String,
    /// Number of annotations.
    #[serde(default)]
    pub nbr_annotations: usize,
}
record!(Instance, "instance");

/// `category.json`.
#[derive(Clone, Debug, Deserialize)]
pub struct Category {
    /// Token.
    pub token: String,
    /// `vehicle.car`, `human.pedestrian.adult`, …
    pub name: String,
}
record!(Category, "category");

/// One table with its token index.
#[derive(Debug)]
pub struct Table<T> {
    /// The file it came from.
    pub path: PathBuf,
    /// The records in file order.
    pub rows: Vec<T>,
    index: HashMap<String, usize>,
}

impl<T: Record> Table<T> {
    /// Reads `<dir>/<T::TABLE>.json`.
    pub fn read(dir: &Path) -> Result<Self> {
        let path = dir.join(format!("{}.json", T::TABLE));
        if !path.is_file() {
            return Err(Error::format(
                &path,
                format!("missing table {}: expected the file {}", T::TABLE, path.display()),
            ));
        }
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let rows: Vec<T> = serde_json::from_slice(&bytes)
            .map_err(|e| Error::format(&path, format!("table {} does not parse: {e}", T::TABLE)))?;
        let mut index = HashMap::with_capacity(rows.len());
        for (i, r) in rows.iter().enumerate() {
            if index.insert(r.token().to_string(), i).is_some() {
                return Err(Error::format(&path, format!("{} {}: token appears twice", T::TABLE, r.token())));
            }
        }
        Ok(Table { path, rows, index })
    }

    /// The row index of a token.
    pub fn index_of(&self, token: &str) -> Option<usize> {
        self.index.get(token).copied()
    }

    /// The record of a token.
    pub fn get(&self, token: &str) -> Option<&T> {
        self.index_of(token).and_then(|i| self.rows.get(i))
    }

    /// The record of a token that `referrer` (in file `from`) names in `field`; a dangling
    /// token is an error naming all of them.
    pub fn resolve(&self, token: &str, from: &Path, referrer: &str, field: &str) -> Result<&T> {
        self.get(token).ok_or_else(|| {
            Error::format(
                from,
                format!("{referrer}: {field} = {token}: no such token in {}", self.path.display()),
            )
        })
    }

    /// Like [`Table::resolve`], for optional links (`prev` / `next`): an empty token is `None`.
    pub fn resolve_link(&self, token: &str, from: &Path, referrer: &str, field: &str) -> Result<Option<&T>> {
        if token.is_empty() {
            Ok(None)
        } else {
            self.resolve(token, from, referrer, field).map(Some)
        }
    }
}

/// All tables the loader reads, references checked.
#[derive(Debug)]
pub struct Tables {
    /// `scene.json`.
    pub scene: Table<Scene>,
    /// `sample.json`.
    pub sample: Table<Sample>,
    /// `sample_data.json`.
    pub sample_data: Table<SampleData>,
    /// `ego_pose.json`.
    pub ego_pose: Table<EgoPose>,
    /// `calibrated_sensor.json`.
    pub calibrated_sensor: Table<CalibratedSensor>,
    /// `sensor.json`.
    pub sensor: Table<Sensor>,
    /// `log.json`.
    pub log: Table<Log>,
    /// `map.json`.
    pub map: Table<Map>,
    /// `sample_annotation.json`.
    pub sample_annotation: Table<SampleAnnotation>,
    /// `instance.json`.
    pub instance: Table<Instance>,
    /// `category.json`.
    pub category: Table<Category>,
}

impl Tables {
    /// Reads every table of a version folder (`<dataroot>/v1.0-mini`) and checks references.
    pub fn read(version_dir: &Path) -> Result<Self> {
        if !version_dir.is_dir() {
            return Err(Error::format(
                version_dir,
                "not a nuScenes version folder (expected a directory of tables)",
            ));
        }
        let t = Tables {
            scene: Table::read(version_dir)?,
            sample: Table::read(version_dir)?,
            sample_data: Table::read(version_dir)?,
            ego_pose: Table::read(version_dir)?,
            calibrated_sensor: Table::read(version_dir)?,
            sensor: Table::read(version_dir)?,
            log: Table::read(version_dir)?,
            map: Table::read(version_dir)?,
            sample_annotation: Table::read(version_dir)?,
            instance: Table::read(version_dir)?,
            category: Table::read(version_dir)?,
        };
        t.check_references()?;
        Ok(t)
    }

    fn check_references(&self) -> Result<()> {
        let p = &self.scene.path;
        for s in &self.scene.rows {
            let who = format!("scene {}", s.token);
            self.log.resolve(&s.log_token, p, &who, "log_token")?;
            self.sample.resolve(&s.first_sample_token, p, &who, "first_sample_token")?;
            self.sample.resolve(&s.last_sample_token, p, &who, "last_sample_token")?;
        }
        let p = &self.sample.path;
        for s in &self.sample.rows {
            let who = format!("sample {}", s.token);
            self.scene.resolve(&s.scene_token, p, &who, "scene_token")?;
            self.sample.resolve_link(&s.prev, p, &who, "prev")?;
            self.sample.resolve_link(&s.next, p, &who, "next")?;
        }
        let p = &self.sample_data.path;
        for d in &self.sample_data.rows {
            let who = format!("sample_data {}", d.token);
            self.sample.resolve(&d.sample_token, p, &who, "sample_token")?;
            self.ego_pose.resolve(&d.ego_pose_token, p, &who, "ego_pose_token")?;
            self.calibrated_sensor.resolve(&d.calibrated_sensor_token, p, &who, "calibrated_sensor_token")?;
            self.sample_data.resolve_link(&d.prev, p, &who, "prev")?;
            self.sample_data.resolve_link(&d.next, p, &who, "next")?;
        }
        let p = &self.calibrated_sensor.path;
        for c in &self.calibrated_sensor.rows {
            self.sensor.resolve(
                &c.sensor_token,
                p,
                &format!("calibrated_sensor {}", c.token),
                "sensor_token",
            )?;
        }
        let p = &self.map.path;
        for m in &self.map.rows {
            for (i, l) in m.log_tokens.iter().enumerate() {
                self.log.resolve(l, p, &format!("map {}", m.token), &format!("log_tokens[{i}]"))?;
            }
        }
        let p = &self.sample_annotation.path;
        for a in &self.sample_annotation.rows {
            let who = format!("sample_annotation {}", a.token);
            self.sample.resolve(&a.sample_token, p, &who, "sample_token")?;
            self.instance.resolve(&a.instance_token, p, &who, "instance_token")?;
            self.sample_annotation.resolve_link(&a.prev, p, &who, "prev")?;
            self.sample_annotation.resolve_link(&a.next, p, &who, "next")?;
        }
        let p = &self.instance.path;
        for i in &self.instance.rows {
            self.category.resolve(
                &i.category_token,
                p,
                &format!("instance {}", i.token),
                "category_token",
            )?;
        }
        Ok(())
    }
}
