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

/// The first keyframe of a one-scene synthetic dataset generated under `dir` (1 s, no
/// cameras), its sweeps accumulated in its ego frame.
pub fn synthetic_points_in_ego(dir: &Path) -> Vec<Point> {
    use lidar2map_export::data::nuscenes::NuScenesDataset;
    use lidar2map_export::data::sample::{LidarSweep, SampleOptions, TrainingSample};
    use lidar2map_export::data::synth::{generate, GenerateConfig};

    let root = dir.join("synth");
    let config = GenerateConfig {
        out_dir: root.clone(),
        scenes: 1,
        cameras: 0,
        scene_duration_s: 1.0,
        progress: false,
        ..GenerateConfig::default()
    };
    generate(&config).expect("generating the synthetic scene");
    let dataset = NuScenesDataset::open(&root, &config.version).expect("opening the synthetic dataset");
    let scene = dataset.scene_names()[0].clone();
    let frame = dataset.scene_frames(&scene).expect("scene frames").pop().expect("a keyframe");
    let options = SampleOptions { load_points: true, map_grid: None, ..SampleOptions::default() };
    let sample = TrainingSample::load(&frame, None, &options).expect("loading the keyframe");
    let sweeps: Vec<Sweep<'_>> = sample.sweeps.iter().map(LidarSweep::as_sweep).collect();
    accumulate_sweeps(&sweeps, &lidar2map::model_meta::SweepSpec::REFERENCE)
        .expect("accumulating sweeps")
        .points_in_ego
}

/// Largest absolute difference between two logit tensors of the same length.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "logit tensors of different sizes");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Fraction of cells whose arg-max class agrees, for logits laid out `[classes, cells]`
/// (ties go to the lower class).
pub fn argmax_agreement(a: &[f32], b: &[f32], classes: usize) -> f64 {
    assert_eq!(a.len(), b.len(), "logit tensors of different sizes");
    let cells = a.len() / classes;
    let argmax = |v: &[f32], cell: usize| {
        (0..classes).fold(0, |best, c| if v[c * cells + cell] > v[best * cells + cell] { c } else { best })
    };
    (0..cells).filter(|&c| argmax(a, c) == argmax(b, c)).count() as f64 / cells as f64
}
