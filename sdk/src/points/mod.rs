//! Point clouds: the in-memory type and the file readers.
//!
//! Readers return points in the frame the file stores them in (`sensor` for nuScenes and KITTI
//! `.bin` and PCD, `ego` for Argoverse 2); [`crate::sweeps`] moves them into the keyframe's
//! ego frame. Every reader sets [`Point::time_lag_s`] to 0 (one file is one sweep).
//!
//! | format | reader | ring | frame |
//! |---|---|---|---|
//! | nuScenes `.pcd.bin` (N x 5 f32) | [`read_nuscenes_bin`] / [`parse_nuscenes_bin`] | yes | sensor |
//! | KITTI `.bin` (N x 4 f32) | [`read_kitti_bin`] / [`parse_kitti_bin`] | no | sensor |
//! | PCD v0.7 ascii / binary / binary_compressed | [`read_pcd`] / [`parse_pcd`] | no | sensor |
//! | Argoverse 2 `.feather` (feature `av2`) | `read_av2_feather` / `parse_av2_feather` | yes | ego |
//!
//! # Bounded memory
//! No reader accepts more than [`MAX_POINTS_PER_FILE`] points; the count is checked from the
//! file's size or header before anything is allocated ([`crate::Error::TooLarge`]), and files
//! are read through fixed-size buffers, so a huge or lying file is refused without being read.
//!
//! # Empty clouds
//! A format that states its point count may state 0: a PCD with `POINTS 0` or an Argoverse 2
//! file with no rows reads as an empty cloud. A `.bin` file has no header, so a 0-byte `.bin`
//! (typically a failed write) is a [`crate::Error::Format`] error ("no points"); so is any empty
//! file given as PCD or feather, since it lacks even the header.
//!
//! Points are returned as stored, non-finite coordinates included (organized PCD clouds mark
//! missing returns with NaN); pillarization drops what falls outside the grid.

#[cfg(feature = "av2")]
mod av2;
mod bin;
pub mod budget;
mod format;
pub mod intensity;
mod io;
mod lzf;
mod pcd;

use std::path::Path;

#[cfg(feature = "av2")]
pub use av2::{parse_av2_feather, read_av2_feather, AV2_EGO_ORIGIN_HEIGHT_M};
pub use bin::{parse_kitti_bin, parse_nuscenes_bin, read_kitti_bin, read_nuscenes_bin};
pub use format::PointFormat;
pub use pcd::{parse_pcd, read_pcd};

use crate::{Error, Result};

/// The most points any reader accepts from one file: 2^24 = 16,777,216.
///
/// A single sweep of today's sensors holds well under a million points (HDL-32E about 35k,
/// 64-beam about 120k, 128-beam about 260k), so this leaves room for merged multi-sweep files
/// while capping a reader's memory at about 340 MB (20-byte [`Point`] plus 2-byte ring).
pub const MAX_POINTS_PER_FILE: u64 = 1 << 24;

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
    /// Reflectivity scaled to 0..1 ([`intensity::INTENSITY_CONVENTION`]): the readers divide
    /// what the file stores by its full scale (nuScenes and AV2: 255; see [`intensity`]).
    pub intensity: f32,
    /// Time lag behind the keyframe, seconds (0 for the keyframe's own sweep).
    pub time_lag_s: f32,
}

/// A point cloud, with the ring (laser) index of each point when the file has one.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    /// The points.
    pub points: Vec<Point>,
    /// Laser index per point (`ring.len() == points.len()`), or empty when unknown.
    pub ring: Vec<u16>,
    /// Records the reader dropped rather than refuse the file: nuScenes points whose ring
    /// value is not a laser index (one corrupt value should not cost a frame).
    pub dropped_points: usize,
    /// The stored intensity that the reader read as 1.0 (its points' intensities were divided
    /// by it): 255 for nuScenes and Argoverse 2, 1 for a 0..1 file (see [`intensity`]).
    pub intensity_full_scale: f32,
}

impl Default for PointCloud {
    fn default() -> Self {
        PointCloud { points: Vec::new(), ring: Vec::new(), dropped_points: 0, intensity_full_scale: 1.0 }
    }
}

impl PointCloud {
    /// Divides the stored intensities by `full_scale` and records it
    /// ([`PointCloud::intensity_full_scale`]).
    pub(crate) fn normalise_intensity(&mut self, full_scale: f32) {
        intensity::normalise(&mut self.points, full_scale);
        self.intensity_full_scale = full_scale;
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Reads the point file at `path`, stored in `format` (see [`PointFormat::from_path`] to guess
/// it from the file name).
///
/// # Errors
/// [`Error::Io`] if the file cannot be read, [`Error::Format`] if its contents do not follow
/// the format, [`Error::TooLarge`] above [`MAX_POINTS_PER_FILE`] points,
/// [`Error::InvalidArgument`] for [`PointFormat::Av2Feather`] when built without feature `av2`.
pub fn read_points(path: impl AsRef<Path>, format: PointFormat) -> Result<PointCloud> {
    let path = path.as_ref();
    match format {
        PointFormat::NuScenesBin => read_nuscenes_bin(path),
        PointFormat::KittiBin => read_kitti_bin(path),
        PointFormat::Pcd => read_pcd(path),
        #[cfg(feature = "av2")]
        PointFormat::Av2Feather => read_av2_feather(path),
        #[cfg(not(feature = "av2"))]
        PointFormat::Av2Feather => Err(Error::InvalidArgument(format!(
            "{}: Argoverse 2 feather files need the lidar2map feature `av2`, which this build lacks",
            path.display()
        ))),
    }
}

/// Checks a point count taken from a file's size or header against [`MAX_POINTS_PER_FILE`];
/// `source` says where the count came from (for the message).
fn check_point_count(points: u64, name: &Path, source: &str) -> Result<usize> {
    if points > MAX_POINTS_PER_FILE {
        return Err(Error::TooLarge {
            path: name.to_path_buf(),
            what: format!(
                "{points} points ({source}), more than MAX_POINTS_PER_FILE = {MAX_POINTS_PER_FILE}"
            ),
        });
    }
    usize::try_from(points).map_err(|_| Error::TooLarge {
        path: name.to_path_buf(),
        what: format!("{points} points do not fit in memory"),
    })
}
