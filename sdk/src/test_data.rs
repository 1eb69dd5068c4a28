//! Where the unit tests find the shared real data (nuScenes, Argoverse 2, Velodyne clouds, maps).

use std::path::{Path, PathBuf};

/// The shared folder beside the repository, or `LIDAR2MAP_SHARED_DIR` when set.
pub(crate) fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}
