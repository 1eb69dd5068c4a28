//! Shared helpers for the end-to-end tests.

use std::path::{Path, PathBuf};

use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map::pose::Pose;
use lidar2map::sweeps::{accumulate_sweeps, Sweep};

/// The shared data folder beside the repository (`LIDAR2MAP_SHARED_DIR` overrides it).
pub fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

/// The nuScenes sample's LIDAR_TOP sweep in the ego frame (its `lidar2ego` from info.json),
/// near-sensor points removed as in training.
pub fn nuscenes_points_in_ego() -> Vec<Point> {
    let dir = shared_dir().join("data/nuscenes-sample");
    // The file holds NaN box velocities (Python's JSON); they are not needed here.
    let text = std::fs::read_to_string(dir.join("info.json")).unwrap().replace("NaN", "null");
    let info: serde_json::Value = serde_json::from_str(&text).unwrap();
    let lidar = &info["data_list"][0]["lidar_points"];
    let m: Vec<Vec<f64>> = serde_json::from_value(lidar["lidar2ego"].clone()).unwrap();
    let mut rows = [[0f64; 4]; 4];
    for (r, row) in m.iter().enumerate() {
        rows[r].copy_from_slice(row);
    }
    let ego_from_sensor = Pose::from_matrix_row_major(&rows).unwrap();
    let cloud =
        read_points(dir.join(lidar["lidar_path"].as_str().unwrap()), PointFormat::NuScenesBin).unwrap();
    assert_eq!(cloud.len(), 34_688);
    let sweep = Sweep {
        points_in_sensor: &cloud.points,
        ego_from_sensor,
        world_from_ego: Pose::identity(),
        timestamp_s: 0.0,
    };
    accumulate_sweeps(&[sweep], &lidar2map::model_meta::SweepSpec::REFERENCE).unwrap().points_in_ego
}
