//! Shared helpers for the end-to-end tests.

use std::path::{Path, PathBuf};

use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map::pose::Pose;
use lidar2map::sweeps::{accumulate_sweeps, Sweep};

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The shared data folder beside the repository (`LIDAR2MAP_SHARED_DIR` overrides it).
pub fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join("../shared"))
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

/// What [`check_generated_file`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Drift {
    /// The checked-in file equals the generated text.
    UpToDate,
    /// `bless_var` was set: the checked-in file was rewritten with the generated text.
    Blessed,
}

/// The drift check of a checked-in generated file (the C header, the imported model): the
/// file at `checked_in` (repository-relative) must equal `generated`. With the environment
/// variable `bless_var` set, the file is rewritten instead. On a mismatch it panics with the
/// first differing line, keeps the generated text in the temporary directory, and names
/// `rerun` (the command that regenerates the file with `bless_var` set).
pub fn check_generated_file(checked_in: &str, generated: &str, bless_var: &str, rerun: &str) -> Drift {
    let path = repo_root().join(checked_in);
    if std::env::var_os(bless_var).is_some() {
        std::fs::write(&path, generated).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        println!("rewrote {checked_in}");
        return Drift::Blessed;
    }
    let found = std::fs::read_to_string(&path).unwrap_or_default();
    if found == generated {
        return Drift::UpToDate;
    }
    let file_name = path.file_name().and_then(|n| n.to_str()).unwrap_or("generated");
    let kept = std::env::temp_dir().join(format!("lidar2map.generated.{file_name}"));
    let kept = std::fs::write(&kept, generated)
        .map(|()| kept.display().to_string())
        .unwrap_or_else(|_| "(not kept)".into());
    let first_diff = found
        .lines()
        .zip(generated.lines())
        .enumerate()
        .find(|(_, (a, b))| a != b)
        .map(|(i, (a, b))| {
            format!("first difference at line {}:\n  checked in: {a}\n  generated:  {b}", i + 1)
        })
        .unwrap_or_else(|| {
            format!("lengths differ: {} vs {} lines", found.lines().count(), generated.lines().count())
        });
    panic!(
        "{checked_in} is out of date with the code that generates it ({first_diff}).\n\
         The generated text is at {kept}; `diff -u {checked_in} {kept}` shows all changes.\n\
         To update it: {bless_var}=1 {rerun}"
    );
}
