//! A nuScenes-layout dataset (real v1.0-mini / trainval, or one lidar2map generated) read
//! into [`FrameRecord`]s, one per keyframe.
//!
//! Layout: `<dataroot>/<version>/*.json` tables, `samples/` and `sweeps/` files named by
//! `sample_data.filename`, and `maps/expansion/<location>.json` maps.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use lidar2map::pose::Pose;
use lidar2map::{Error, Result};

use super::tables::{SampleData, Tables};
use crate::data::map_expansion::MapExpansion;
use crate::data::rasterize::MapGeometry;
use crate::data::sample::{BoxRecord, CameraRecord, FrameRecord, SweepFormat, SweepRecord};

/// How frames are assembled.
#[derive(Clone, Debug, PartialEq)]
pub struct NuScenesOptions {
    /// The LiDAR channel (`LIDAR_TOP`).
    pub lidar_channel: String,
    /// Sweeps per frame, the keyframe included (3: the keyframe and the two before it,
    /// followed through `sample_data.prev`). Fewer at the start of a log.
    pub sweeps: usize,
}

impl Default for NuScenesOptions {
    fn default() -> Self {
        NuScenesOptions { lidar_channel: "LIDAR_TOP".to_string(), sweeps: 3 }
    }
}

/// A nuScenes-layout dataset with its tables loaded and indexed.
#[derive(Debug)]
pub struct NuScenesDataset {
    /// The data root.
    pub dataroot: PathBuf,
    /// The version (`v1.0-mini`).
    pub version: String,
    /// The tables.
    pub tables: Tables,
    /// Frame assembly options.
    pub options: NuScenesOptions,
    /// Keyframe `sample_data` rows per sample row.
    keyframe_data: HashMap<usize, Vec<usize>>,
    /// `sample_annotation` rows per sample row.
    annotations: HashMap<usize, Vec<usize>>,
}

fn us_to_s(us: i64) -> f64 {
    us as f64 * 1e-6
}

impl NuScenesDataset {
    /// Opens `<dataroot>/<version>` with default options.
    pub fn open(dataroot: &Path, version: &str) -> Result<Self> {
        Self::open_with(dataroot, version, NuScenesOptions::default())
    }

    /// Opens `<dataroot>/<version>`, checking every table and reference.
    pub fn open_with(dataroot: &Path, version: &str, options: NuScenesOptions) -> Result<Self> {
        if options.sweeps == 0 {
            return Err(Error::InvalidArgument("nuScenes options: sweeps must be >= 1".into()));
        }
        let tables = Tables::read(&dataroot.join(version))?;
        let mut keyframe_data: HashMap<usize, Vec<usize>> = HashMap::new();
        for (i, d) in tables.sample_data.rows.iter().enumerate() {
            if d.is_key_frame {
                if let Some(s) = tables.sample.index_of(&d.sample_token) {
                    keyframe_data.entry(s).or_default().push(i);
                }
            }
        }
        let mut annotations: HashMap<usize, Vec<usize>> = HashMap::new();
        for (i, a) in tables.sample_annotation.rows.iter().enumerate() {
            if let Some(s) = tables.sample.index_of(&a.sample_token) {
                annotations.entry(s).or_default().push(i);
            }
        }
        Ok(NuScenesDataset {
            dataroot: dataroot.to_path_buf(),
            version: version.to_string(),
            tables,
            options,
            keyframe_data,
            annotations,
        })
    }

    /// Scene names in table order.
    pub fn scene_names(&self) -> Vec<String> {
        self.tables.scene.rows.iter().map(|s| s.name.clone()).collect()
    }

    /// The map location of a scene (its log's `location`).
    pub fn scene_location(&self, scene_name: &str) -> Result<String> {
        let scene = self.scene_by_name(scene_name)?;
        let log = self.tables.log.resolve(
            &scene.log_token,
            &self.tables.scene.path,
            &format!("scene {}", scene.token),
            "log_token",
        )?;
        Ok(log.location.clone())
    }

    fn scene_by_name(&self, name: &str) -> Result<&super::tables::Scene> {
        self.tables.scene.rows.iter().find(|s| s.name == name).ok_or_else(|| {
            Error::InvalidArgument(format!("{}: no scene named {name:?}", self.tables.scene.path.display()))
        })
    }

    /// The keyframe sample tokens of a scene in time order (following `sample.next`).
    pub fn scene_sample_tokens(&self, scene_name: &str) -> Result<Vec<String>> {
        let scene = self.scene_by_name(scene_name)?;
        let t = &self.tables;
        let mut out = Vec::new();
        let mut token = scene.first_sample_token.clone();
        while !token.is_empty() {
            if out.len() > t.sample.rows.len() {
                return Err(Error::format(
                    &t.sample.path,
                    format!("scene {}: sample.next chain loops", scene.name),
                ));
            }
            let s = t.sample.resolve(&token, &t.sample.path, &format!("scene {}", scene.name), "next")?;
            if s.scene_token != scene.token {
                return Err(Error::format(
                    &t.sample.path,
                    format!(
                        "sample {}: reached from scene {} but scene_token is {}",
                        s.token, scene.name, s.scene_token
                    ),
                ));
            }
            out.push(s.token.clone());
            if s.token == scene.last_sample_token {
                break;
            }
            token = s.next.clone();
        }
        Ok(out)
    }

    /// The frames of one scene, in time order.
    pub fn scene_frames(&self, scene_name: &str) -> Result<Vec<FrameRecord>> {
        self.scene_sample_tokens(scene_name)?.iter().map(|t| self.frame(t)).collect()
    }

    /// The frames of every scene, scene by scene.
    pub fn all_frames(&self) -> Result<Vec<FrameRecord>> {
        let mut out = Vec::new();
        for name in self.scene_names() {
            out.extend(self.scene_frames(&name)?);
        }
        Ok(out)
    }

    fn ego_pose_of(&self, d: &SampleData) -> Result<Pose> {
        let t = &self.tables;
        let pose = t.ego_pose.resolve(
            &d.ego_pose_token,
            &t.sample_data.path,
            &format!("sample_data {}", d.token),
            "ego_pose_token",
        )?;
        Pose::from_translation_quaternion(pose.translation, pose.rotation)
            .map_err(|e| Error::format(&t.ego_pose.path, format!("ego_pose {}: {e}", pose.token)))
    }

    fn calibration_of(
        &self,
        d: &SampleData,
    ) -> Result<(&super::tables::CalibratedSensor, &super::tables::Sensor, Pose)> {
        let t = &self.tables;
        let cs = t.calibrated_sensor.resolve(
            &d.calibrated_sensor_token,
            &t.sample_data.path,
            &format!("sample_data {}", d.token),
            "calibrated_sensor_token",
        )?;
        let sensor = t.sensor.resolve(
            &cs.sensor_token,
            &t.calibrated_sensor.path,
            &format!("calibrated_sensor {}", cs.token),
            "sensor_token",
        )?;
        let pose = Pose::from_translation_quaternion(cs.translation, cs.rotation).map_err(|e| {
            Error::format(&t.calibrated_sensor.path, format!("calibrated_sensor {}: {e}", cs.token))
        })?;
        Ok((cs, sensor, pose))
    }

    /// The frame of one keyframe sample.
    pub fn frame(&self, sample_token: &str) -> Result<FrameRecord> {
        let t = &self.tables;
        let si = t.sample.index_of(sample_token).ok_or_else(|| {
            Error::InvalidArgument(format!(
                "{}: no sample with token {sample_token}",
                t.sample.path.display()
            ))
        })?;
        let sample = &t.sample.rows[si];
        let scene = t.scene.resolve(
            &sample.scene_token,
            &t.sample.path,
            &format!("sample {}", sample.token),
            "scene_token",
        )?;
        let log =
            t.log.resolve(&scene.log_token, &t.scene.path, &format!("scene {}", scene.token), "log_token")?;

        let mut lidar_key: Option<&SampleData> = None;
        let mut cameras = Vec::new();
        for &di in self.keyframe_data.get(&si).map(Vec::as_slice).unwrap_or(&[]) {
            let d = &t.sample_data.rows[di];
            let (cs, sensor, ego_from_sensor) = self.calibration_of(d)?;
            if sensor.channel == self.options.lidar_channel {
                lidar_key = Some(d);
            } else if sensor.modality == "camera" {
                let k = &cs.camera_intrinsic;
                if k.len() != 3 || k.iter().any(|row| row.len() != 3) {
                    return Err(Error::format(
                        &t.calibrated_sensor.path,
                        format!(
                            "calibrated_sensor {}: camera_intrinsic: expected 3 x 3, found {k:?}",
                            cs.token
                        ),
                    ));
                }
                let intrinsics = [0, 1, 2].map(|r| [k[r][0], k[r][1], k[r][2]]);
                cameras.push(CameraRecord {
                    channel: sensor.channel.clone(),
                    path: self.dataroot.join(&d.filename),
                    width_px: d.width,
                    height_px: d.height,
                    intrinsics,
                    ego_from_camera: ego_from_sensor,
                    world_from_ego: self.ego_pose_of(d)?,
                    timestamp_s: us_to_s(d.timestamp),
                });
            }
        }
        cameras.sort_by(|a, b| a.channel.cmp(&b.channel));
        let lidar_key = lidar_key.ok_or_else(|| {
            Error::format(
                &t.sample_data.path,
                format!(
                    "sample {}: no keyframe sample_data of channel {}",
                    sample.token, self.options.lidar_channel
                ),
            )
        })?;

        let mut sweeps = Vec::with_capacity(self.options.sweeps);
        let mut current = Some(lidar_key);
        while let Some(d) = current {
            if sweeps.len() == self.options.sweeps {
                break;
            }
            let (_, _, ego_from_sensor) = self.calibration_of(d)?;
            let path = self.dataroot.join(&d.filename);
            if !path.is_file() {
                let what = format!(
                    "LiDAR file missing: {} names it for sample_data {} (filename {:?})",
                    t.sample_data.path.display(),
                    d.token,
                    d.filename
                );
                return Err(Error::io(&path, std::io::Error::new(std::io::ErrorKind::NotFound, what)));
            }
            sweeps.push(SweepRecord {
                path,
                format: SweepFormat::NuScenesBin,
                ego_from_sensor,
                world_from_ego: self.ego_pose_of(d)?,
                timestamp_s: us_to_s(d.timestamp),
                is_key_frame: d.is_key_frame && d.token == lidar_key.token,
            });
            current = t.sample_data.resolve_link(
                &d.prev,
                &t.sample_data.path,
                &format!("sample_data {}", d.token),
                "prev",
            )?;
        }

        let mut boxes = Vec::new();
        for &ai in self.annotations.get(&si).map(Vec::as_slice).unwrap_or(&[]) {
            let a = &t.sample_annotation.rows[ai];
            let who = format!("sample_annotation {}", a.token);
            let inst =
                t.instance.resolve(&a.instance_token, &t.sample_annotation.path, &who, "instance_token")?;
            let cat = t.category.resolve(
                &inst.category_token,
                &t.instance.path,
                &format!("instance {}", inst.token),
                "category_token",
            )?;
            let world_from_box = Pose::from_translation_quaternion(a.translation, a.rotation)
                .map_err(|e| Error::format(&t.sample_annotation.path, format!("{who}: {e}")))?;
            boxes.push(BoxRecord {
                category: cat.name.clone(),
                instance: inst.token.clone(),
                world_from_box,
                width_m: a.size[0],
                length_m: a.size[1],
                height_m: a.size[2],
            });
        }

        Ok(FrameRecord {
            scene: scene.name.clone(),
            token: sample.token.clone(),
            location: log.location.clone(),
            timestamp_s: us_to_s(lidar_key.timestamp),
            world_from_ego: sweeps.first().map(|s| s.world_from_ego).unwrap_or_else(Pose::identity),
            sweeps,
            cameras,
            boxes,
        })
    }

    /// Reads the map of a location (`maps/expansion/<location>.json`) as HDMapNet geometry.
    pub fn map_geometry(&self, location: &str) -> Result<MapGeometry> {
        Ok(MapExpansion::read(&MapExpansion::path_for(&self.dataroot, location))?.to_map_geometry())
    }
}
