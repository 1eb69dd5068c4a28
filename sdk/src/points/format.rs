//! [`PointFormat`]: which reader a point file needs.

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use crate::{Error, Result};

/// The point-file formats the SDK reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PointFormat {
    /// nuScenes `.pcd.bin`: N x 5 little-endian f32 (x, y, z, intensity, ring), sensor frame.
    NuScenesBin,
    /// KITTI `.bin`: N x 4 little-endian f32 (x, y, z, intensity), sensor frame.
    KittiBin,
    /// PCD v0.7 (ascii, binary or binary_compressed) with fields x, y, z, intensity.
    Pcd,
    /// Argoverse 2 LiDAR sweep: Arrow IPC (Feather v2) file, ego frame.
    Av2Feather,
}

impl PointFormat {
    /// Every format, in the order of [`PointFormat::name`]'s list.
    pub const ALL: [PointFormat; 4] =
        [PointFormat::NuScenesBin, PointFormat::KittiBin, PointFormat::Pcd, PointFormat::Av2Feather];

    /// The short name [`FromStr`] accepts: `nuscenes`, `kitti`, `pcd` or `av2`.
    pub fn name(self) -> &'static str {
        match self {
            PointFormat::NuScenesBin => "nuscenes",
            PointFormat::KittiBin => "kitti",
            PointFormat::Pcd => "pcd",
            PointFormat::Av2Feather => "av2",
        }
    }

    /// Guesses the format from the file name's extension (case-insensitive):
    /// `.pcd.bin` → nuScenes, other `.bin` → KITTI, `.pcd` → PCD, `.feather` → Argoverse 2.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming the file and the known extensions.
    pub fn from_path(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let file_name = path.file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default();
        if file_name.ends_with(".pcd.bin") {
            Ok(PointFormat::NuScenesBin)
        } else if file_name.ends_with(".bin") {
            Ok(PointFormat::KittiBin)
        } else if file_name.ends_with(".pcd") {
            Ok(PointFormat::Pcd)
        } else if file_name.ends_with(".feather") {
            Ok(PointFormat::Av2Feather)
        } else {
            Err(Error::InvalidArgument(format!(
                "{}: cannot tell the point format from the file name; known extensions: \
                 .pcd.bin (nuscenes), .bin (kitti), .pcd (pcd), .feather (av2)",
                path.display()
            )))
        }
    }
}

impl fmt::Display for PointFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PointFormat {
    type Err = Error;

    /// Parses `nuscenes`, `kitti`, `pcd` or `av2` (case-insensitive).
    fn from_str(s: &str) -> Result<Self> {
        let wanted = s.trim().to_lowercase();
        PointFormat::ALL.into_iter().find(|f| f.name() == wanted).ok_or_else(|| {
            let names: Vec<&str> = PointFormat::ALL.iter().map(|f| f.name()).collect();
            Error::InvalidArgument(format!("unknown point format {s:?}; accepted: {}", names.join(", ")))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_name_lists_accepted() {
        for f in PointFormat::ALL {
            assert_eq!(f.name().parse::<PointFormat>().unwrap(), f);
            assert_eq!(f.to_string(), f.name());
        }
        assert_eq!("  KITTI ".parse::<PointFormat>().unwrap(), PointFormat::KittiBin);
        let msg = "las".parse::<PointFormat>().unwrap_err().to_string();
        assert!(msg.contains("\"las\"") && msg.contains("nuscenes, kitti, pcd, av2"), "{msg}");
    }

    #[test]
    fn guesses_from_extension() {
        let cases = [
            ("a/n015__LIDAR_TOP__1.pcd.bin", PointFormat::NuScenesBin),
            ("0000000048.BIN", PointFormat::KittiBin),
            ("scan.pcd", PointFormat::Pcd),
            ("315966265259836000.feather", PointFormat::Av2Feather),
        ];
        for (p, f) in cases {
            assert_eq!(PointFormat::from_path(p).unwrap(), f, "{p}");
        }
        let e = PointFormat::from_path("cloud.las").unwrap_err();
        assert!(e.to_string().contains("cloud.las") && e.to_string().contains(".feather"), "{e}");
        assert!(PointFormat::from_path("").is_err());
    }
}
