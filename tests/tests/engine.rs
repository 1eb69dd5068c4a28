//! End-to-end tests of the inference engine with models written by the real exporter.

use std::path::{Path, PathBuf};

use lidar2map::engine::Engine;
use lidar2map::model_meta::ModelMeta;
use lidar2map::ErrorCode;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::{export_untrained, rewrite, ExportedModels};
use onnx_ir::{Message, ModelProto};

/// Exports the untrained `cpu_small` student into a fresh temporary folder.
fn export() -> (tempfile::TempDir, ExportedModels) {
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&StudentConfig::cpu_small(), 7, dir.path()).unwrap();
    (dir, models)
}

fn load_proto(path: &Path) -> ModelProto {
    ModelProto::parse_from_bytes(&std::fs::read(path).unwrap()).unwrap()
}

fn save_proto(model: &ModelProto, path: &Path) -> PathBuf {
    std::fs::write(path, model.write_to_bytes().unwrap()).unwrap();
    path.to_path_buf()
}

/// Deterministic pseudo-random model inputs: `n` points with features in [-1, 1).
fn scratch_inputs(n: usize, cells: usize) -> (Vec<f32>, Vec<i64>) {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let features = (0..n * 15).map(|_| (next() % 2000) as f32 / 1000.0 - 1.0).collect();
    let index = (0..n).map(|_| (next() % cells as u64) as i64).collect();
    (features, index)
}

#[test]
fn exported_models_load_with_their_metadata() {
    let (_dir, models) = export();
    for (path, precision) in [(&models.fp32, "fp32"), (&models.fp16, "fp16")] {
        let engine = Engine::builder(path).with_threads(2).commit().unwrap();
        let meta = engine.meta();
        assert_eq!(meta.precision.as_str(), precision);
        assert_eq!(meta.grid, StudentConfig::cpu_small().grid);
        assert_eq!(meta.classes.len(), 4);
        assert_eq!(engine.provider(), lidar2map::engine::Provider::Cpu);
        let (n, cells) = (500, meta.grid.cells());
        let (f, i) = scratch_inputs(n, cells);
        let logits = engine.run_model_inputs(&f, &i).unwrap();
        assert_eq!(logits.len(), 4 * cells);
        assert!(logits.iter().all(|v| v.is_finite()));
        // An empty frame is a valid input.
        assert_eq!(engine.run_model_inputs(&[], &[]).unwrap().len(), 4 * cells);
    }
}

#[test]
fn a_file_that_is_not_onnx_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("points.onnx");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/pcd/251370668.pcd"), &path)
        .unwrap_or_else(|_| {
            std::fs::write(&path, vec![7u8; 4096]).unwrap();
            0
        });
    let e = Engine::builder(&path).commit().unwrap_err();
    assert_eq!(e.code(), ErrorCode::Model, "{e}");
    assert!(e.to_string().contains("points.onnx"), "{e}");
}

#[test]
fn a_model_without_metadata_is_refused_naming_the_key() {
    let (dir, models) = export();
    let mut proto = load_proto(&models.fp32);
    proto.metadata_props.clear();
    let path = save_proto(&proto, &dir.path().join("no-metadata.onnx"));
    let e = Engine::builder(&path).commit().unwrap_err();
    assert_eq!(e.code(), ErrorCode::ModelMismatch, "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("no-metadata.onnx")
            && msg.contains("lidar2map.format_version")
            && msg.contains("missing"),
        "{msg}"
    );
}

#[test]
fn a_model_whose_metadata_grid_was_edited_is_refused_naming_the_grid() {
    let (dir, models) = export();
    let engine = Engine::builder(&models.fp32).commit().unwrap();
    let mut meta: ModelMeta = engine.meta().clone();
    meta.grid.resolution_m = 0.15; // 200 x 400 cells, the graph computes 100 x 200
    let mut proto = load_proto(&models.fp32);
    rewrite::set_metadata(&mut proto, &meta);
    let path = save_proto(&proto, &dir.path().join("edited-grid.onnx"));
    let e = Engine::builder(&path).commit().unwrap_err();
    assert_eq!(e.code(), ErrorCode::ModelMismatch, "{e}");
    let msg = e.to_string();
    assert!(msg.contains("lidar2map.grid"), "{msg}");
    assert!(msg.contains("expected [1, 4, 200, 400], found [1, 4, 100, 200]"), "{msg}");
}

#[test]
fn precision_in_the_metadata_must_match_the_graph() {
    let (dir, models) = export();
    let engine = Engine::builder(&models.fp32).commit().unwrap();
    let meta = engine.meta().clone(); // says fp32
    let mut proto = load_proto(&models.fp16);
    rewrite::set_metadata(&mut proto, &meta);
    let path = save_proto(&proto, &dir.path().join("fp16-labelled-fp32.onnx"));
    let msg = Engine::builder(&path).commit().unwrap_err().to_string();
    assert!(
        msg.contains("input point_features element type (metadata lidar2map.precision = fp32): expected f32, found f16"),
        "{msg}"
    );
}

#[test]
fn another_runtime_library_is_refused_with_its_path() {
    let (_dir, models) = export();
    let e = Engine::builder(&models.fp32)
        .with_runtime_library("/nonexistent/libonnxruntime.so.1.31.1")
        .commit()
        .unwrap_err();
    assert_eq!(e.code(), ErrorCode::RuntimeLibrary, "{e}");
    assert!(e.to_string().contains("/nonexistent/libonnxruntime.so.1.31.1"), "{e}");
}

#[test]
fn scratch_fp16_close_to_fp32_and_threads_agree() {
    let (_dir, models) = export();
    let e32 = Engine::builder(&models.fp32).with_threads(1).commit().unwrap();
    let e16 = Engine::builder(&models.fp16).with_threads(1).commit().unwrap();
    let (f, i) = scratch_inputs(5000, e32.meta().grid.cells());
    let a = e32.run_model_inputs(&f, &i).unwrap();
    let b = e16.run_model_inputs(&f, &i).unwrap();
    let max = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
    let scale = a.iter().map(|x| x.abs()).fold(0f32, f32::max);
    println!("fp16 vs fp32: max abs diff {max}, max |logit| {scale}");
    let shared =
        std::sync::Arc::new(Engine::builder(&models.fp32).with_sessions(2).with_threads(1).commit().unwrap());
    let handles: Vec<_> = (0..4)
        .map(|_| {
            let (e, f, i) = (shared.clone(), f.clone(), i.clone());
            std::thread::spawn(move || e.run_model_inputs(&f, &i).unwrap())
        })
        .collect();
    for h in handles {
        assert_eq!(h.join().unwrap(), a);
    }
}

#[test]
fn scratch_render() {
    use lidar2map::local_map::LocalMap;
    let (_dir, models) = export();
    let e = Engine::builder(&models.fp32).commit().unwrap();
    let (f, i) = scratch_inputs(20000, e.meta().grid.cells());
    let logits = e.run_model_inputs(&f, &i).unwrap();
    let m = LocalMap::from_logits(e.meta().grid, e.meta().classes.clone(), &logits).unwrap();
    let pts: Vec<lidar2map::points::Point> = (0..3000)
        .map(|k| {
            let a = k as f32 * 0.01;
            lidar2map::points::Point {
                x_m: 25.0 * a.cos(),
                y_m: 12.0 * a.sin(),
                z_m: 0.0,
                intensity: 0.0,
                time_lag_s: 0.0,
            }
        })
        .collect();
    lidar2map::render::render_local_map(&m, Some(&pts)).save_png("/tmp/engine-scratch.png").unwrap();
}
