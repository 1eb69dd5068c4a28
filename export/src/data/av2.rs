//! Argoverse 2 sensor logs (`<log>/`): LiDAR feathers, `city_SE3_egovehicle` poses,
//! calibration, cuboids and the log's vector map, adapted to [`FrameRecord`]s and the
//! HDMapNet classes.
//!
//! Layout: `sensors/lidar/<timestamp_ns>.feather` (points in the ego frame),
//! `city_SE3_egovehicle.feather` (`world_from_ego`; world = the city frame),
//! `calibration/egovehicle_SE3_sensor.feather`, `calibration/intrinsics.feather` (optional:
//! without them the log has no cameras, which LiDAR-only use does not need),
//! `annotations.feather` (cuboids in the ego frame of their timestamp),
//! `map/log_map_archive_*.json` (lane segments, pedestrian crossings, drivable areas) and,
//! when present, `sensors/cameras/<name>/<timestamp_ns>.jpg`.
//!
//! Frames: AV2's `egovehicle` origin is the centre of the rear axle, about 0.33 m above the
//! road; the ego frame of [`FrameRecord`]s (nuScenes' and the models') has it on the road. The
//! reader moves it down by the log's [`Av2Log::ego_origin_height_m`] (see
//! [`super::av2_ground`]): each sweep's `ego_from_sensor` is that height along z (the file's
//! frame seen from the road-level ego), `world_from_ego` and the cameras' `ego_from_camera`
//! are adjusted to match, so world-frame geometry (points, cuboids, the map) is unchanged.
//!
//! Map → classes: a lane boundary is a divider when it is painted (mark type not `NONE` /
//! `UNKNOWN`), except a `SOLID_WHITE` edge line on a side without a neighbouring lane (the
//! road's outer edge, which the boundary class covers); pedestrian crossings give their
//! `edge1` and `edge2`; drivable-area polygons are the boundary areas.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float16Type, Float32Type, Float64Type, Int16Type, Int32Type, Int64Type, Int8Type, UInt16Type, UInt32Type,
    UInt64Type, UInt8Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use lidar2map::pose::Pose;
use lidar2map::{Error, Result};
use serde::Deserialize;

use super::av2_ground::{find_ground_files, EgoHeightSource, GroundSurface};
use super::geometry::{Point2, Polygon, Polyline};
use super::map_expansion::drop_closing_vertex;
use super::rasterize::MapGeometry;
use super::sample::{BoxRecord, CameraRecord, FrameRecord, SweepFormat, SweepRecord};

/// A feather (Arrow IPC file) read whole.
struct Feather {
    path: PathBuf,
    batches: Vec<RecordBatch>,
}

impl Feather {
    fn read(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let reader = arrow_ipc::reader::FileReader::try_new_buffered(file, None)
            .map_err(|e| Error::format(path, format!("not an Arrow IPC (feather v2) file: {e}")))?;
        let batches = reader
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| Error::format(path, format!("Arrow IPC batch: {e}")))?;
        Ok(Feather { path: path.to_path_buf(), batches })
    }

    fn rows(&self) -> usize {
        self.batches.iter().map(RecordBatch::num_rows).sum()
    }

    fn columns(&self, name: &str) -> Result<Vec<&ArrayRef>> {
        self.batches
            .iter()
            .map(|b| {
                b.column_by_name(name).ok_or_else(|| {
                    let have: Vec<String> = b.schema().fields().iter().map(|f| f.name().clone()).collect();
                    Error::format(&self.path, format!("missing column {name:?} (columns: {have:?})"))
                })
            })
            .collect()
    }

    /// A numeric column as f64 (any float or integer type; nulls are an error).
    fn f64s(&self, name: &str) -> Result<Vec<f64>> {
        let mut out = Vec::with_capacity(self.rows());
        for col in self.columns(name)? {
            if col.null_count() > 0 {
                return Err(Error::format(&self.path, format!("column {name:?} has null values")));
            }
            macro_rules! push {
                ($t:ty) => {
                    out.extend(col.as_primitive::<$t>().values().iter().map(|v| f64::from(*v)))
                };
            }
            match col.data_type() {
                DataType::Float16 => {
                    out.extend(col.as_primitive::<Float16Type>().values().iter().map(|v| v.to_f64()))
                }
                DataType::Float32 => push!(Float32Type),
                DataType::Float64 => push!(Float64Type),
                DataType::Int8 => push!(Int8Type),
                DataType::Int16 => push!(Int16Type),
                DataType::Int32 => push!(Int32Type),
                DataType::Int64 => {
                    out.extend(col.as_primitive::<Int64Type>().values().iter().map(|v| *v as f64))
                }
                DataType::UInt8 => push!(UInt8Type),
                DataType::UInt16 => push!(UInt16Type),
                DataType::UInt32 => push!(UInt32Type),
                DataType::UInt64 => {
                    out.extend(col.as_primitive::<UInt64Type>().values().iter().map(|v| *v as f64))
                }
                other => {
                    return Err(Error::format(
                        &self.path,
                        format!("column {name:?}: expected a number, found {other}"),
                    ))
                }
            }
        }
        Ok(out)
    }

    /// An integer column as exact i64 (timestamps).
    fn i64s(&self, name: &str) -> Result<Vec<i64>> {
        let mut out = Vec::with_capacity(self.rows());
        for col in self.columns(name)? {
            match col.data_type() {
                DataType::Int64 => out.extend(col.as_primitive::<Int64Type>().values().iter().copied()),
                DataType::UInt64 => out.extend(
                    col.as_primitive::<UInt64Type>()
                        .values()
                        .iter()
                        .map(|v| i64::try_from(*v).unwrap_or(i64::MAX)),
                ),
                DataType::Int32 => {
                    out.extend(col.as_primitive::<Int32Type>().values().iter().map(|v| i64::from(*v)))
                }
                other => {
                    return Err(Error::format(
                        &self.path,
                        format!("column {name:?}: expected int64, found {other}"),
                    ))
                }
            }
        }
        Ok(out)
    }

    /// A string column (utf8, large utf8, utf8 view or a dictionary of utf8).
    fn strings(&self, name: &str) -> Result<Vec<String>> {
        let mut out = Vec::with_capacity(self.rows());
        for col in self.columns(name)? {
            let values: Vec<Option<&str>> = match col.data_type() {
                DataType::Utf8 => col.as_string::<i32>().iter().collect(),
                DataType::LargeUtf8 => col.as_string::<i64>().iter().collect(),
                DataType::Utf8View => col.as_string_view().iter().collect(),
                DataType::Dictionary(_, v) if **v == DataType::Utf8 => {
                    let dict = col.as_any_dictionary();
                    let keys = dict.normalized_keys();
                    let strs = dict.values().as_string::<i32>();
                    keys.iter().map(|&k| if k < strs.len() { Some(strs.value(k)) } else { None }).collect()
                }
                other => {
                    return Err(Error::format(
                        &self.path,
                        format!("column {name:?}: expected a string, found {other}"),
                    ))
                }
            };
            for v in values {
                out.push(
                    v.ok_or_else(|| Error::format(&self.path, format!("column {name:?} has null values")))?
                        .to_string(),
                );
            }
        }
        Ok(out)
    }

    /// Poses from the columns qw, qx, qy, qz, tx_m, ty_m, tz_m.
    fn poses(&self) -> Result<Vec<Pose>> {
        let q = ["qw", "qx", "qy", "qz"].map(|c| self.f64s(c));
        let t = ["tx_m", "ty_m", "tz_m"].map(|c| self.f64s(c));
        let [qw, qx, qy, qz] = q;
        let [tx, ty, tz] = t;
        let (qw, qx, qy, qz, tx, ty, tz) = (qw?, qx?, qy?, qz?, tx?, ty?, tz?);
        (0..qw.len())
            .map(|i| {
                Pose::from_translation_quaternion([tx[i], ty[i], tz[i]], [qw[i], qx[i], qy[i], qz[i]])
                    .map_err(|e| Error::format(&self.path, format!("row {i}: {e}")))
            })
            .collect()
    }
}

/// One camera's calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct Av2Camera {
    /// Sensor name (`ring_front_center`, …).
    pub name: String,
    /// Pinhole intrinsics K, row-major.
    pub intrinsics: [[f64; 3]; 3],
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Extrinsics, from AV2's rear-axle ego frame (as `egovehicle_SE3_sensor`).
    pub ego_from_camera: Pose,
}

/// An Argoverse 2 sensor log.
#[derive(Clone, Debug)]
pub struct Av2Log {
    /// The log folder.
    pub dir: PathBuf,
    /// The log id (from the map archive's name, else the folder name).
    pub log_id: String,
    /// The city code (`PIT`, …) from the map archive's name.
    pub city: String,
    /// AV2's `city_SE3_egovehicle` by timestamp (ns): the rear-axle frame, not yet moved to the
    /// road (see [`Av2Log::pose_at`]).
    pub poses: BTreeMap<i64, Pose>,
    /// Height of AV2's ego origin above the road, metres, and where it came from.
    pub ego_origin_height_m: f64,
    /// The source of [`Av2Log::ego_origin_height_m`].
    pub ego_origin_height_source: EgoHeightSource,
    /// LiDAR sweep timestamps (ns), ascending, with their files.
    pub lidar_sweeps: Vec<(i64, PathBuf)>,
    /// Sensor extrinsics by sensor name.
    pub extrinsics: BTreeMap<String, Pose>,
    /// Camera calibrations.
    pub cameras: Vec<Av2Camera>,
    /// The vector-map file.
    pub map_path: PathBuf,
    /// Cuboids by timestamp (ns), in the world frame.
    pub boxes: BTreeMap<i64, Vec<BoxRecord>>,
    /// Sweeps per frame, the keyframe included (default 3).
    pub sweeps_per_frame: usize,
}

/// Largest gap allowed between a sweep's timestamp and the nearest pose, ns.
const POSE_TOLERANCE_NS: i64 = 50_000_000;

/// [`Error::Io`] (not found) naming `path` with `what` when it does not exist.
fn require(path: &Path, what: &str) -> Result<()> {
    if path.exists() {
        Ok(())
    } else {
        Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, what.to_string())))
    }
}

fn timestamp_from_stem(path: &Path) -> Option<i64> {
    path.file_stem()?.to_str()?.parse().ok()
}

fn sorted_files(dir: &Path, ext: &str) -> Result<Vec<(i64, PathBuf)>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        if path.extension().and_then(|e| e.to_str()) == Some(ext) {
            if let Some(t) = timestamp_from_stem(&path) {
                out.push((t, path));
            }
        }
    }
    out.sort();
    Ok(out)
}

impl Av2Log {
    /// Opens a log folder: poses, sweep list, calibration (when `calibration/` is there; the
    /// log has no cameras without it), cuboids and the map's location.
    ///
    /// # Errors
    /// [`Error::Io`] naming the file when the poses (`city_SE3_egovehicle.feather`), the LiDAR
    /// folder (`sensors/lidar/`) or the map folder is absent; [`Error::Format`] when
    /// `sensors/lidar/` holds no sweep, `map/` no `log_map_archive_*.json`, or a file is not
    /// what it should be.
    pub fn open(dir: &Path) -> Result<Self> {
        let pose_path = dir.join("city_SE3_egovehicle.feather");
        require(&pose_path, "the log's ego poses (city_SE3_egovehicle.feather) are missing")?;
        let pose_file = Feather::read(&pose_path)?;
        let stamps = pose_file.i64s("timestamp_ns")?;
        let poses: BTreeMap<i64, Pose> = stamps.into_iter().zip(pose_file.poses()?).collect();

        let lidar_dir = dir.join("sensors").join("lidar");
        require(
            &lidar_dir,
            "the log's LiDAR folder sensors/lidar/ (<timestamp_ns>.feather sweeps) is missing",
        )?;
        let lidar_sweeps = sorted_files(&lidar_dir, "feather")?;
        if lidar_sweeps.is_empty() {
            return Err(Error::format(&lidar_dir, "no <timestamp_ns>.feather LiDAR sweeps"));
        }

        let ext_path = dir.join("calibration").join("egovehicle_SE3_sensor.feather");
        let extrinsics: BTreeMap<String, Pose> = if ext_path.is_file() {
            let ext_file = Feather::read(&ext_path)?;
            ext_file.strings("sensor_name")?.into_iter().zip(ext_file.poses()?).collect()
        } else {
            BTreeMap::new()
        };
        let intr_path = dir.join("calibration").join("intrinsics.feather");
        let mut cameras = Vec::new();
        if intr_path.is_file() && ext_path.is_file() {
            let f = Feather::read(&intr_path)?;
            let names = f.strings("sensor_name")?;
            let [fx, fy, cx, cy, w, h] =
                ["fx_px", "fy_px", "cx_px", "cy_px", "width_px", "height_px"].map(|c| f.f64s(c));
            let (fx, fy, cx, cy, w, h) = (fx?, fy?, cx?, cy?, w?, h?);
            for (i, name) in names.into_iter().enumerate() {
                let ego_from_camera = *extrinsics.get(&name).ok_or_else(|| {
                    Error::format(
                        &intr_path,
                        format!("camera {name}: no extrinsics in egovehicle_SE3_sensor.feather"),
                    )
                })?;
                cameras.push(Av2Camera {
                    name,
                    intrinsics: [[fx[i], 0.0, cx[i]], [0.0, fy[i], cy[i]], [0.0, 0.0, 1.0]],
                    width_px: w[i] as u32,
                    height_px: h[i] as u32,
                    ego_from_camera,
                });
            }
        }

        let map_dir = dir.join("map");
        require(&map_dir, "the log's vector map folder map/ (log_map_archive_*.json) is missing")?;
        let map_path = std::fs::read_dir(&map_dir)
            .map_err(|e| Error::io(&map_dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("log_map_archive_") && n.ends_with(".json"))
            })
            .ok_or_else(|| Error::format(&map_dir, "no log_map_archive_*.json vector map"))?;
        // log_map_archive_<log id>____<CITY>_city_<n>.json
        let stem = map_path.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
        let rest = stem.trim_start_matches("log_map_archive_");
        let (log_id, city) = match rest.split_once("____") {
            Some((id, tail)) => (id.to_string(), tail.split('_').next().unwrap_or_default().to_string()),
            None => (dir.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string(), String::new()),
        };

        let measured = match find_ground_files(&map_dir) {
            Some((npy, sim2)) => GroundSurface::read(&npy, &sim2)?.ego_origin_height_m(poses.values()),
            None => None,
        };
        let (ego_origin_height_m, ego_origin_height_source) = match measured {
            Some((h, n)) => (h, EgoHeightSource::GroundRaster { poses: n }),
            None => (lidar2map::points::AV2_EGO_ORIGIN_HEIGHT_M, EgoHeightSource::Nominal),
        };
        let mut log = Av2Log {
            dir: dir.to_path_buf(),
            log_id,
            city,
            poses,
            ego_origin_height_m,
            ego_origin_height_source,
            lidar_sweeps,
            extrinsics,
            cameras,
            map_path,
            boxes: BTreeMap::new(),
            sweeps_per_frame: 3,
        };
        let ann_path = dir.join("annotations.feather");
        if ann_path.is_file() {
            log.boxes = log.read_boxes(&ann_path)?;
        }
        Ok(log)
    }

    fn read_boxes(&self, path: &Path) -> Result<BTreeMap<i64, Vec<BoxRecord>>> {
        let f = Feather::read(path)?;
        let stamps = f.i64s("timestamp_ns")?;
        let uuids = f.strings("track_uuid")?;
        let cats = f.strings("category")?;
        let [l, w, h] = ["length_m", "width_m", "height_m"].map(|c| f.f64s(c));
        let (l, w, h) = (l?, w?, h?);
        let ego_from_box = f.poses()?;
        let mut out: BTreeMap<i64, Vec<BoxRecord>> = BTreeMap::new();
        for i in 0..stamps.len() {
            // Cuboids whose timestamp has no pose cannot be placed in the world: skip them.
            // They are given in AV2's rear-axle frame, as its pose.
            let Ok(world_from_axle) = self.axle_pose_at(stamps[i]) else { continue };
            out.entry(stamps[i]).or_default().push(BoxRecord {
                category: cats[i].clone(),
                instance: uuids[i].clone(),
                world_from_box: world_from_axle.then(&ego_from_box[i]),
                length_m: l[i],
                width_m: w[i],
                height_m: h[i],
            });
        }
        Ok(out)
    }

    /// `world_from_ego` at a timestamp, the ego frame on the road: the nearest pose within
    /// 50 ms, moved down by [`Av2Log::ego_origin_height_m`].
    pub fn pose_at(&self, timestamp_ns: i64) -> Result<Pose> {
        Ok(self.axle_pose_at(timestamp_ns)?.then(&self.ego_from_axle().inverse()))
    }

    /// `ego_from_sensor` of AV2's rear-axle frame (the frame of its sweeps, cuboids and
    /// extrinsics): a lift by the origin height along z.
    pub fn ego_from_axle(&self) -> Pose {
        Pose::from_translation_m([0.0, 0.0, self.ego_origin_height_m])
    }

    /// AV2's own `city_SE3_egovehicle` at a timestamp: the nearest pose within 50 ms.
    fn axle_pose_at(&self, timestamp_ns: i64) -> Result<Pose> {
        let before = self.poses.range(..=timestamp_ns).next_back();
        let after = self.poses.range(timestamp_ns..).next();
        let best = [before, after]
            .into_iter()
            .flatten()
            .min_by_key(|(t, _)| (*t - timestamp_ns).abs())
            .filter(|(t, _)| (*t - timestamp_ns).abs() <= POSE_TOLERANCE_NS);
        best.map(|(_, p)| *p).ok_or_else(|| {
            Error::format(
                self.dir.join("city_SE3_egovehicle.feather"),
                format!("no ego pose within 50 ms of timestamp_ns {timestamp_ns}"),
            )
        })
    }

    fn camera_records(&self, timestamp_ns: i64) -> Result<Vec<CameraRecord>> {
        let mut out = Vec::new();
        for cam in &self.cameras {
            let dir = self.dir.join("sensors").join("cameras").join(&cam.name);
            if !dir.is_dir() {
                continue;
            }
            let images = sorted_files(&dir, "jpg")?;
            let Some((t, path)) = images.into_iter().min_by_key(|(t, _)| (*t - timestamp_ns).abs()) else {
                continue;
            };
            out.push(CameraRecord {
                channel: cam.name.clone(),
                path,
                width_px: cam.width_px,
                height_px: cam.height_px,
                intrinsics: cam.intrinsics,
                ego_from_camera: self.ego_from_axle().then(&cam.ego_from_camera),
                world_from_ego: self.pose_at(t)?,
                timestamp_s: t as f64 * 1e-9,
            });
        }
        Ok(out)
    }

    /// One frame per LiDAR sweep: that sweep and up to `sweeps_per_frame - 1` earlier ones.
    pub fn frames(&self) -> Result<Vec<FrameRecord>> {
        let mut out = Vec::with_capacity(self.lidar_sweeps.len());
        for k in 0..self.lidar_sweeps.len() {
            let (t_key, _) = self.lidar_sweeps[k];
            let sweeps = (0..self.sweeps_per_frame.max(1))
                .filter_map(|back| k.checked_sub(back))
                .map(|i| {
                    let (t, path) = &self.lidar_sweeps[i];
                    Ok(SweepRecord {
                        path: path.clone(),
                        format: SweepFormat::Av2Feather,
                        ego_from_sensor: self.ego_from_axle(),
                        world_from_ego: self.pose_at(*t)?,
                        timestamp_s: *t as f64 * 1e-9,
                        is_key_frame: i == k,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            out.push(FrameRecord {
                scene: self.log_id.clone(),
                token: t_key.to_string(),
                location: self.city.clone(),
                timestamp_s: t_key as f64 * 1e-9,
                world_from_ego: self.pose_at(t_key)?,
                sweeps,
                cameras: self.camera_records(t_key)?,
                boxes: self.boxes.get(&t_key).cloned().unwrap_or_default(),
            });
        }
        Ok(out)
    }

    /// The log's vector map mapped onto the three classes (see the module doc).
    pub fn map_geometry(&self) -> Result<MapGeometry> {
        read_av2_map(&self.map_path)
    }
}

#[derive(Deserialize)]
struct Av2Xyz {
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
struct Av2LaneSegment {
    left_lane_boundary: Vec<Av2Xyz>,
    right_lane_boundary: Vec<Av2Xyz>,
    left_lane_mark_type: String,
    right_lane_mark_type: String,
    #[serde(default)]
    left_neighbor_id: Option<i64>,
    #[serde(default)]
    right_neighbor_id: Option<i64>,
}

#[derive(Deserialize)]
struct Av2Crossing {
    edge1: Vec<Av2Xyz>,
    edge2: Vec<Av2Xyz>,
}

#[derive(Deserialize)]
struct Av2Area {
    area_boundary: Vec<Av2Xyz>,
}

#[derive(Deserialize)]
struct Av2Map {
    lane_segments: BTreeMap<String, Av2LaneSegment>,
    pedestrian_crossings: BTreeMap<String, Av2Crossing>,
    drivable_areas: BTreeMap<String, Av2Area>,
}

fn xy(points: &[Av2Xyz]) -> Vec<Point2> {
    points.iter().map(|p| [p.x, p.y]).collect()
}

/// Whether a lane mark counts as a divider (see the module doc).
fn is_divider_mark(mark: &str, has_neighbour: bool) -> bool {
    match mark {
        "NONE" | "UNKNOWN" | "" => false,
        "SOLID_WHITE" => has_neighbour,
        _ => true,
    }
}

/// Reads an Argoverse 2 vector map (`log_map_archive_*.json`) onto the three classes.
pub fn read_av2_map(path: &Path) -> Result<MapGeometry> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let map: Av2Map = serde_json::from_slice(&bytes)
        .map_err(|e| Error::format(path, format!("not an AV2 vector map: {e}")))?;
    let mut geometry = MapGeometry::default();
    for (id, lane) in &map.lane_segments {
        for (side, line, mark, neighbour) in [
            ("left", &lane.left_lane_boundary, &lane.left_lane_mark_type, lane.left_neighbor_id),
            ("right", &lane.right_lane_boundary, &lane.right_lane_mark_type, lane.right_neighbor_id),
        ] {
            if line.len() < 2 {
                return Err(Error::format(
                    path,
                    format!(
                        "lane_segments {id}: {side}_lane_boundary has {} points, expected >= 2",
                        line.len()
                    ),
                ));
            }
            if is_divider_mark(mark, neighbour.is_some()) {
                geometry.dividers.push(xy(line));
            }
        }
    }
    for (id, c) in &map.pedestrian_crossings {
        for (name, edge) in [("edge1", &c.edge1), ("edge2", &c.edge2)] {
            if edge.len() < 2 {
                return Err(Error::format(
                    path,
                    format!("pedestrian_crossings {id}: {name} has {} points", edge.len()),
                ));
            }
            geometry.ped_crossing_lines.push(xy(edge) as Polyline);
        }
    }
    for (id, a) in &map.drivable_areas {
        let mut exterior = xy(&a.area_boundary);
        drop_closing_vertex(&mut exterior);
        if exterior.len() < 3 {
            return Err(Error::format(
                path,
                format!("drivable_areas {id}: area_boundary has {} points", exterior.len()),
            ));
        }
        geometry.boundary_areas.push(Polygon { exterior, holes: Vec::new() });
    }
    Ok(geometry)
}
