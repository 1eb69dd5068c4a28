//! Point clouds: the in-memory type and the file readers.
//!
//! Readers return points in the frame the file stores them in (`sensor` for nuScenes and KITTI
//! `.bin` and PCD, `ego` for Argoverse 2); [`crate::sweeps`] moves them into the keyframe's
//! ego frame.

/// One LiDAR return. Coordinates are metres in the frame named by whoever holds the cloud.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Point {
    /// x, metres.
    pub x_m: f32,
    /// y, metres.
    pub y_m: f32,
    /// z, metres.
    pub z_m: f32,
    /// Reflectance as the sensor reports it (nuScenes and AV2: 0..255; KITTI: 0..1).
    pub intensity: f32,
    /// Time lag behind the keyframe, seconds (0 for the keyframe's own sweep).
    pub time_lag_s: f32,
}

/// A point cloud, with the ring (laser) index of each point when the file has one.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// The points.
    pub points: Vec<Point>,
    /// Laser index per point (`ring.len() == points.len()`), or empty when unknown.
    pub ring: Vec<u16>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}
