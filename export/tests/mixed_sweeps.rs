//! `TrainConfig::mixed_sweep_counts` on a generated dataset, prepared as `lidar2map train`
//! prepares it: a training keyframe drawn to 1 sweep is exactly the keyframe prepared with a
//! 1-sweep configuration, one drawn to all sweeps is the unmixed one, every count occurs, and
//! validation frames keep every sweep.

use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;

use lidar2map_export::data::source::Dataset;
use lidar2map_export::data::synth::{generate, GenerateConfig};
use lidar2map_export::train::dataset::{prepare_dataset, sweeps_for, PreparedSample, PreparedSet};
use lidar2map_export::train::{Distillation, TrainConfig};

fn by_token(samples: &[PreparedSample]) -> HashMap<&str, &PreparedSample> {
    samples.iter().map(|s| (s.token.as_str(), s)).collect()
}

#[test]
fn training_frames_carry_one_to_all_sweeps_and_validation_all() {
    let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mixed_sweeps");
    let _ = std::fs::remove_dir_all(&root);
    let data = root.join("data");
    let cfg = GenerateConfig {
        out_dir: data.clone(),
        scenes: 5,
        seed: 3,
        cameras: 0,
        scene_duration_s: 3.0,
        towns: 1,
        town_grid: (3, 3),
        traffic: 2,
        pedestrians: 2,
        progress: false,
        ..GenerateConfig::default()
    };
    generate(&cfg).unwrap();
    let prepare = |sweeps: u32, mixed: bool| -> PreparedSet {
        let mut config = TrainConfig::cpu_demo();
        config.distillation = Distillation::Baseline;
        config.sweeps.sweeps = sweeps;
        config.mixed_sweep_counts = mixed;
        let mut dataset = Dataset::open(&data, None).unwrap();
        prepare_dataset(&mut dataset, &config, &root.join("cache")).unwrap()
    };
    let (all, one, mixed) = (prepare(3, false), prepare(1, false), prepare(3, true));
    assert!(!mixed.train.is_empty() && !mixed.val.is_empty());
    assert_eq!(mixed.val, all.val, "validation frames keep every sweep");
    let (all_by, one_by) = (by_token(&all.train), by_token(&one.train));
    let mut counts = BTreeSet::new();
    for s in &mixed.train {
        let k = sweeps_for(&s.token, 3);
        counts.insert(k);
        match k {
            1 => assert_eq!(s, one_by[s.token.as_str()], "{}: drawn to 1 sweep", s.token),
            3 => assert_eq!(s, all_by[s.token.as_str()], "{}: drawn to 3 sweeps", s.token),
            _ => {
                // More than the keyframe's sweep, at most as many as all three (the point
                // budget may already be full at two).
                let (fewer, more) = (one_by[s.token.as_str()], all_by[s.token.as_str()]);
                assert!(
                    fewer.num_points() < s.num_points() && s.num_points() <= more.num_points(),
                    "{}: 2 sweeps hold {} points, 1 sweep {}, 3 sweeps {}",
                    s.token,
                    s.num_points(),
                    fewer.num_points(),
                    more.num_points()
                );
            }
        }
    }
    assert_eq!(counts, BTreeSet::from([1, 2, 3]), "every sweep count is drawn");
}
