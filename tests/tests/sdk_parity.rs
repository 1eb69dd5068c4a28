//! The deployed path against the training path: the Rust SDK's ONNX Runtime output for an
//! exported student equals Burn's forward of the same student on the same pillars (the real
//! nuScenes sample and a synthetic keyframe), and Python's `onnxruntime` gives the SDK's numbers.
//!
//! Needs the Python venv of `scripts/provision-ort.sh`; fails, rather than skips, without it.

use lidar2map::engine::Engine;
use lidar2map::model_meta::{INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES};
use lidar2map::pillars::{pillarize, Pillars};
use lidar2map_export::burn::prelude::Device;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::verify::{self, NpyArray, NpyData};
use lidar2map_export::onnx::{export_untrained, untrained_student};
use lidar2map_tests::{argmax_agreement, max_abs_diff, nuscenes_points_in_ego, synthetic_points_in_ego};

const SEED: u64 = 11;

/// Python `onnxruntime` on the same pillars (FP32 model).
fn python_logits(
    python: &std::path::Path,
    model: &std::path::Path,
    p: &Pillars,
    work: &std::path::Path,
) -> Vec<f32> {
    let n = p.cell_index.len();
    let features = NpyArray { shape: vec![n, 15], data: NpyData::F32(p.features.clone()) };
    let index = NpyArray { shape: vec![n, 1], data: NpyData::I64(p.cell_index.clone()) };
    let outs = verify::run_onnxruntime(
        python,
        model,
        &[(INPUT_POINT_FEATURES, &features), (INPUT_POINT_CELL_INDEX, &index)],
        work,
    )
    .unwrap();
    outs[0].1.to_f32()
}

#[test]
fn sdk_onnxruntime_equals_burn_and_python_on_real_and_synthetic_frames() {
    let python = verify::python().unwrap_or_else(|e| panic!("{e}"));
    let config = StudentConfig::cpu_small();
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&config, SEED, dir.path()).unwrap();
    let model = untrained_student(&config, SEED).unwrap();
    let device = Device::flex();
    let fp32 = Engine::builder(&models.fp32).with_threads(1).commit().unwrap();
    let fp16 = Engine::builder(&models.fp16).with_threads(1).commit().unwrap();
    let classes = config.classes.len();

    let frames = [
        ("nuscenes sample", nuscenes_points_in_ego()),
        ("synthetic keyframe", synthetic_points_in_ego(dir.path())),
    ];
    for (name, points) in frames {
        let pillars = pillarize(&points, &config.grid).unwrap();
        assert!(pillars.num_pillars > 1_000, "{name}: {} pillars", pillars.num_pillars);
        let burn = model.forward_host(&pillars.features, &pillars.cell_index, &device).unwrap();
        let sdk32 = fp32.run_logits(&pillars).unwrap();
        let sdk16 = fp16.run_logits(&pillars).unwrap();
        let d32 = max_abs_diff(&sdk32, &burn);
        let (a32, a16) = (argmax_agreement(&sdk32, &burn, classes), argmax_agreement(&sdk16, &burn, classes));
        println!(
            "{name}: {} points, {} pillars: SDK FP32 vs Burn max|dlogit| {d32:.2e}, argmax {:.4} %; SDK FP16 vs Burn max|dlogit| {:.2e}, argmax {:.4} %",
            points.len(),
            pillars.num_pillars,
            100.0 * a32,
            max_abs_diff(&sdk16, &burn),
            100.0 * a16
        );
        assert!(d32 <= 1e-3, "{name}: FP32 max |dlogit| {d32} > 1e-3");
        assert!(a32 >= 0.999, "{name}: FP32 argmax agreement {a32} < 99.9 %");
        assert!(a16 >= 0.995, "{name}: FP16 argmax agreement {a16} < 99.5 %");

        // The same file in Python's onnxruntime gives the SDK's logits.
        let work = dir.path().join(name.replace(' ', "_"));
        let py = python_logits(&python, &models.fp32, &pillars, &work);
        let dpy = max_abs_diff(&py, &sdk32);
        println!("{name}: Python onnxruntime vs SDK max|dlogit| {dpy:.2e}");
        assert!(dpy <= 1e-5, "{name}: Python onnxruntime and the SDK differ by {dpy}");
    }
}
