//! End to end: export the untrained `cpu_small` student, check both files with
//! `onnx.checker` (full check), and compare Python ONNX Runtime's logits with Burn's forward
//! on the same random-but-valid points.
//!
//! Needs the Python venv of `scripts/provision-ort.sh` (`<repo>/.venv/bin/python`, or
//! `LIDAR2MAP_PYTHON`); fails, rather than skips, without it.

use std::collections::HashMap;
use std::path::Path;

use half::f16;
use lidar2map::model_meta::{
    ModelMeta, Precision, INPUT_POINT_CELL_INDEX, INPUT_POINT_FEATURES, OUTPUT_LOGITS,
};
use lidar2map::GridSpec;
use lidar2map_export::model::init::SplitMix64;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::verify::{self, NpyArray, NpyData};
use lidar2map_export::onnx::{export_untrained, untrained_student};

const SEED: u64 = 7;

/// `n` points spread over the grid with plausible feature values; the cell index is the
/// point's own cell. Returns (features row-major [n, 15], cell index [n]).
fn random_points(grid: &GridSpec, n: usize, seed: u64) -> (Vec<f32>, Vec<i64>) {
    let mut rng = SplitMix64::new(seed);
    let mut features = Vec::with_capacity(n * 15);
    let mut index = Vec::with_capacity(n);
    while index.len() < n {
        let x = rng.uniform(grid.x_min_m, grid.x_max_m);
        let y = rng.uniform(grid.y_min_m, grid.y_max_m);
        let z = rng.uniform(-2.0, 3.0);
        let Some((row, col)) = grid.cell_of(x, y, z) else { continue };
        let (cx, cy) = grid.cell_centre_m(row, col);
        let count = 1.0 + rng.below(40) as f32;
        let jitter = |rng: &mut SplitMix64| rng.uniform(-0.2, 0.2);
        let (mx, my, mz) = (x + jitter(&mut rng), y + jitter(&mut rng), z + jitter(&mut rng));
        features.extend_from_slice(&[
            x,
            y,
            z,
            rng.uniform(0.0, 1.0),
            rng.uniform(0.0, 0.1),
            count,
            x - mx,
            y - my,
            z - mz,
            mx,
            my,
            mz,
            x - cx,
            y - cy,
            z,
        ]);
        index.push((row * grid.cols() + col) as i64);
    }
    (features, index)
}

fn argmax_agreement(a: &[f32], b: &[f32], classes: usize) -> f64 {
    let cells = a.len() / classes;
    let argmax = |v: &[f32], cell: usize| {
        (0..classes).max_by(|&i, &j| v[i * cells + cell].total_cmp(&v[j * cells + cell])).unwrap_or(0)
    };
    let same = (0..cells).filter(|&c| argmax(a, c) == argmax(b, c)).count();
    same as f64 / cells as f64
}

fn meta_of(description: &serde_json::Value, path: &Path) -> ModelMeta {
    let props: HashMap<String, String> = description["metadata"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_str().unwrap().to_string()))
        .collect();
    ModelMeta::from_props(path, &props).unwrap()
}

#[test]
fn cpu_small_export_checks_and_matches_burn_in_onnxruntime() {
    let python = verify::python().unwrap_or_else(|e| panic!("{e}"));
    let config = StudentConfig::cpu_small();
    let dir = tempfile::tempdir().unwrap();
    let out = export_untrained(&config, SEED, dir.path()).unwrap();

    // Both files pass the full checker and carry the contract.
    for (path, precision, elem) in
        [(&out.fp32, Precision::Fp32, "FLOAT"), (&out.fp16, Precision::Fp16, "FLOAT16")]
    {
        let d = verify::check_model(&python, path).unwrap();
        assert_eq!(d["opsets"]["ai.onnx"], 18, "{d}");
        assert_eq!(d["inputs"][0]["name"], INPUT_POINT_FEATURES);
        assert_eq!(d["inputs"][0]["elem_type"], elem);
        assert_eq!(d["inputs"][0]["shape"], serde_json::json!(["num_points", 15]));
        assert_eq!(d["inputs"][1]["name"], INPUT_POINT_CELL_INDEX);
        assert_eq!(d["inputs"][1]["elem_type"], "INT64");
        assert_eq!(d["inputs"][1]["shape"], serde_json::json!(["num_points", 1]));
        assert_eq!(d["outputs"][0]["name"], OUTPUT_LOGITS);
        assert_eq!(d["outputs"][0]["elem_type"], elem);
        assert_eq!(
            d["outputs"][0]["shape"],
            serde_json::json!([1, 4, config.grid.rows(), config.grid.cols()])
        );
        let meta = meta_of(&d, path);
        assert_eq!(meta.precision, precision);
        assert_eq!(meta.grid, config.grid);
        assert_eq!(meta.classes, config.classes);
    }

    let model = untrained_student(&config, SEED).unwrap();
    let device = burn_device();
    let classes = config.classes.len();
    // The dynamic axis: a single point, a typical frame, the reference maximum.
    for (n, seed) in [(1usize, 1u64), (20_000, 2), (81_920, 3)] {
        let (features, index) = random_points(&config.grid, n, seed);
        let burn_logits = model.forward_host(&features, &index, &device).unwrap();
        let index_arr = NpyArray { shape: vec![n, 1], data: NpyData::I64(index.clone()) };

        let f32_in = NpyArray { shape: vec![n, 15], data: NpyData::F32(features.clone()) };
        let work = dir.path().join(format!("fp32_{n}"));
        let outs = verify::run_onnxruntime(
            &python,
            &out.fp32,
            &[(INPUT_POINT_FEATURES, &f32_in), (INPUT_POINT_CELL_INDEX, &index_arr)],
            &work,
        )
        .unwrap();
        let ort32 = outs[0].1.to_f32();
        assert_eq!(ort32.len(), burn_logits.len());
        let max_abs = ort32.iter().zip(&burn_logits).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let agree32 = argmax_agreement(&ort32, &burn_logits, classes);
        println!("N = {n}: FP32 max|dlogit| = {max_abs:.2e}, argmax agreement {:.4}%", 100.0 * agree32);
        assert!(max_abs <= 1e-3, "FP32 max |dlogit| {max_abs} > 1e-3 at N = {n}");
        assert!(agree32 >= 0.999, "FP32 argmax agreement {agree32} < 99.9% at N = {n}");

        let f16_in = NpyArray {
            shape: vec![n, 15],
            data: NpyData::F16(features.iter().map(|&v| f16::from_f32(v)).collect()),
        };
        let work = dir.path().join(format!("fp16_{n}"));
        let outs = verify::run_onnxruntime(
            &python,
            &out.fp16,
            &[(INPUT_POINT_FEATURES, &f16_in), (INPUT_POINT_CELL_INDEX, &index_arr)],
            &work,
        )
        .unwrap();
        assert!(matches!(outs[0].1.data, NpyData::F16(_)), "FP16 model must output float16");
        let ort16 = outs[0].1.to_f32();
        let max16 = ort16.iter().zip(&burn_logits).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        let agree16 = argmax_agreement(&ort16, &burn_logits, classes);
        println!("N = {n}: FP16 max|dlogit| = {max16:.2e}, argmax agreement {:.4}%", 100.0 * agree16);
        assert!(agree16 >= 0.995, "FP16 argmax agreement {agree16} < 99.5% at N = {n}");
    }
}

fn burn_device() -> lidar2map_export::burn::prelude::Device {
    lidar2map_export::burn::prelude::Device::flex()
}
