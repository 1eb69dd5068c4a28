//! The dataset-independent frame records and the training sample.
//!
//! A loader (nuScenes layout, Argoverse 2) describes each keyframe as a [`FrameRecord`]: file
//! paths plus poses, no pixel or point data. [`FrameRecord`]s are cheap to list; loading one
//! gives a [`TrainingSample`] with the LiDAR sweeps read and the ground truth rasterised.
//!
//! Frames: `sensor`, `ego`, `world` as in [`lidar2map::pose`]. Every sweep and camera carries
//! its own `world_from_ego` (taken at its own timestamp), so the SDK's multi-sweep
//! accumulation can move points into the keyframe's ego frame.

use std::path::PathBuf;

use lidar2map::points::PointCloud;
use lidar2map::pose::Pose;
use lidar2map::Result;

use super::rasterize::MapLabels;

/// The file format of a LiDAR sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SweepFormat {
    /// nuScenes `.pcd.bin`: N x 5 little-endian f32 (x, y, z, intensity, ring), sensor frame.
    NuScenesBin,
    /// Argoverse 2 LiDAR feather (Arrow IPC): points already in the ego frame.
    Av2Feather,
}

/// One LiDAR sweep on disk with its poses.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepRecord {
    /// The point file.
    pub path: PathBuf,
    /// Its format.
    pub format: SweepFormat,
    /// The LiDAR's extrinsics (for AV2, whose files hold points in its rear-axle frame, the lift
    /// of that frame onto the road: [`super::av2::Av2Log::ego_from_axle`]).
    pub ego_from_sensor: Pose,
    /// The ego pose at this sweep's timestamp.
    pub world_from_ego: Pose,
    /// The sweep's timestamp, seconds.
    pub timestamp_s: f64,
    /// Whether this sweep is the keyframe itself.
    pub is_key_frame: bool,
}

/// One camera image on disk with its calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraRecord {
    /// The camera's channel (`CAM_FRONT`, AV2 `ring_front_center`, …).
    pub channel: String,
    /// The image file (JPEG).
    pub path: PathBuf,
    /// Image width, pixels (0 when the table does not say).
    pub width_px: u32,
    /// Image height, pixels (0 when the table does not say).
    pub height_px: u32,
    /// Pinhole intrinsics K, row-major: `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub intrinsics: [[f64; 3]; 3],
    /// The camera's extrinsics (camera frame: x right, y down, z forward).
    pub ego_from_camera: Pose,
    /// The ego pose at the image's timestamp.
    pub world_from_ego: Pose,
    /// The image's timestamp, seconds.
    pub timestamp_s: f64,
}

impl CameraRecord {
    /// The camera in the keyframe's ego frame:
    /// `keyframe_ego_from_world · world_from_ego(image time) · ego_from_camera`.
    pub fn keyframe_ego_from_camera(&self, world_from_keyframe_ego: &Pose) -> Pose {
        world_from_keyframe_ego.inverse().then(&self.world_from_ego).then(&self.ego_from_camera)
    }
}

/// A 3D box annotation (a cuboid) in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxRecord {
    /// The dataset's category name (`vehicle.car`, AV2 `REGULAR_VEHICLE`, …).
    pub category: String,
    /// The tracked object's id (nuScenes instance token, AV2 track uuid).
    pub instance: String,
    /// The box's pose: its centre and orientation, box frame x along the length.
    pub world_from_box: Pose,
    /// Length (along box x), metres.
    pub length_m: f64,
    /// Width (along box y), metres.
    pub width_m: f64,
    /// Height (along box z), metres.
    pub height_m: f64,
}

/// Everything known about one keyframe before reading any point or pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRecord {
    /// The scene (nuScenes scene name, AV2 log id).
    pub scene: String,
    /// The keyframe's id (nuScenes sample token, AV2 LiDAR timestamp in ns).
    pub token: String,
    /// The map location (nuScenes `log.location`, AV2 city).
    pub location: String,
    /// The keyframe's timestamp, seconds.
    pub timestamp_s: f64,
    /// The ego pose at the keyframe's LiDAR timestamp.
    pub world_from_ego: Pose,
    /// The keyframe's LiDAR sweep first, then earlier sweeps, newest first.
    pub sweeps: Vec<SweepRecord>,
    /// The cameras of this keyframe.
    pub cameras: Vec<CameraRecord>,
    /// The box annotations of this keyframe.
    pub boxes: Vec<BoxRecord>,
}

/// One LiDAR sweep in memory, in the shape the SDK's multi-sweep accumulation takes.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarSweep {
    /// The points in the sensor frame (the ego frame of this sweep for AV2).
    pub points_in_sensor: PointCloud,
    /// The LiDAR's extrinsics.
    pub ego_from_sensor: Pose,
    /// The ego pose at this sweep's timestamp.
    pub world_from_ego: Pose,
    /// The sweep's timestamp, seconds.
    pub timestamp_s: f64,
}

impl SweepRecord {
    /// Reads the sweep's points.
    pub fn load(&self) -> Result<LidarSweep> {
        let format = match self.format {
            SweepFormat::NuScenesBin => lidar2map::PointFormat::NuScenesBin,
            SweepFormat::Av2Feather => lidar2map::PointFormat::Av2Feather,
        };
        let points_in_sensor = lidar2map::read_points(&self.path, format)?;
        Ok(LidarSweep {
            points_in_sensor,
            ego_from_sensor: self.ego_from_sensor,
            world_from_ego: self.world_from_ego,
            timestamp_s: self.timestamp_s,
        })
    }
}

impl LidarSweep {
    /// The sweep as the SDK's multi-sweep accumulation takes it (borrowing the points).
    pub fn as_sweep(&self) -> lidar2map::sweeps::Sweep<'_> {
        lidar2map::sweeps::Sweep {
            points_in_sensor: &self.points_in_sensor.points,
            ego_from_sensor: self.ego_from_sensor,
            world_from_ego: self.world_from_ego,
            timestamp_s: self.timestamp_s,
        }
    }
}

/// A keyframe ready for training: sweeps read, ground truth rasterised.
#[derive(Clone, Debug)]
pub struct TrainingSample {
    /// The keyframe's record (paths, poses, cameras, boxes).
    pub frame: FrameRecord,
    /// The sweeps read (keyframe first); empty when points were not requested.
    pub sweeps: Vec<LidarSweep>,
    /// The map ground truth on the map grid, when requested.
    pub map: Option<MapLabels>,
    /// The vehicle ground truth (0/1 per cell, row-major `[rows, cols]`), when requested.
    pub vehicles: Option<Vec<u8>>,
}

/// What to load for a [`TrainingSample`].
#[derive(Clone, Debug, PartialEq)]
pub struct SampleOptions {
    /// Read the LiDAR sweeps' points.
    pub load_points: bool,
    /// Rasterise the map ground truth on this grid (the map setting), if set.
    pub map_grid: Option<lidar2map::GridSpec>,
    /// How to rasterise the map.
    pub raster: super::rasterize::RasterOptions,
    /// Rasterise the vehicle ground truth on this grid (a vehicle setting), if set.
    pub vehicle_grid: Option<lidar2map::GridSpec>,
}

impl Default for SampleOptions {
    fn default() -> Self {
        SampleOptions {
            load_points: true,
            map_grid: Some(lidar2map::GridSpec::MAP_SETTING),
            raster: super::rasterize::RasterOptions::default(),
            vehicle_grid: None,
        }
    }
}

impl TrainingSample {
    /// Loads a frame: reads its sweeps and rasterises the requested ground truth from `map`
    /// (the frame's location's map in the world frame; required when a map grid is set).
    pub fn load(
        frame: &FrameRecord,
        map: Option<&super::rasterize::MapGeometry>,
        opts: &SampleOptions,
    ) -> Result<TrainingSample> {
        let sweeps = if opts.load_points {
            frame.sweeps.iter().map(SweepRecord::load).collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        let map_labels = match (&opts.map_grid, map) {
            (Some(grid), Some(map)) => Some(super::rasterize::rasterize_ego_patch(
                map,
                &frame.world_from_ego.to_bev(),
                grid,
                &opts.raster,
            )?),
            (Some(_), None) => {
                return Err(lidar2map::Error::InvalidArgument(format!(
                    "frame {} of scene {}: map ground truth requested but no map for location {:?}",
                    frame.token, frame.scene, frame.location
                )))
            }
            (None, _) => None,
        };
        let vehicles = match &opts.vehicle_grid {
            Some(grid) => {
                Some(super::vehicle_gt::rasterize_vehicles(&frame.boxes, &frame.world_from_ego, grid)?)
            }
            None => None,
        };
        Ok(TrainingSample { frame: frame.clone(), sweeps, map: map_labels, vehicles })
    }
}
