//! End-to-end tests of the inference engine with models written by the real exporter.

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::time::Duration;

use lidar2map::engine::Engine;
use lidar2map::local_map::LocalMap;
use lidar2map::model_meta::{map_classes, IntensitySpec, ModelMeta, Precision};
use lidar2map::pillars::{pillarize, Pillarizer};
use lidar2map::points::budget::fit_to_budget;
use lidar2map::points::intensity;
use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map::render::{read_labels_png, render_local_map, write_labels_png};
use lidar2map::ErrorCode;
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::{export_untrained, rewrite, ExportedModels};
use lidar2map_tests::{nuscenes_points_in_ego, shared_dir};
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

/// `points` (intensity 0..1, as the readers give it) as `engine` pillarizes them: intensity
/// as the model's feature.
fn for_model(engine: &Engine, points: &[Point]) -> Vec<Point> {
    intensity::for_model(Cow::Borrowed(points), &engine.meta().intensity).into_owned()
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
fn the_intensity_feature_scale_of_the_metadata_is_applied_and_version_1_models_load() {
    // Version 1 files carry no lidar2map.intensity; their students were trained on the
    // stored 0..255 values of nuScenes sweeps, i.e. the readers' 0..1 times 255.
    let (dir, models) = export();
    let current = Engine::builder(&models.fp32).commit().unwrap();
    assert_eq!(current.meta().intensity, IntensitySpec::reflectivity(255.0));
    let with_meta = |meta: &ModelMeta, name: &str| {
        let mut proto = load_proto(&models.fp32);
        rewrite::set_metadata(&mut proto, meta);
        save_proto(&proto, &dir.path().join(name))
    };
    let mut v1 = current.meta().clone();
    v1.format_version = 1;
    v1.intensity = IntensitySpec::format_1();
    let legacy = Engine::builder(with_meta(&v1, "v1.onnx")).commit().unwrap();
    assert_eq!(legacy.meta().intensity.feature_scale, 255.0);
    let mut unit = current.meta().clone();
    unit.intensity = IntensitySpec::reflectivity(1.0);
    let unit = Engine::builder(with_meta(&unit, "unit.onnx")).commit().unwrap();

    // The real nuScenes sweep, read (0..1). Each engine's local map is its graph's on the
    // points scaled by its feature scale; scales 255 and 1 give different logits.
    let points = nuscenes_points_in_ego();
    assert!(points.iter().all(|p| (0.0..=1.0).contains(&p.intensity)));
    let grid = current.meta().grid;
    let stored: Vec<Point> = points.iter().map(|p| Point { intensity: p.intensity * 255.0, ..*p }).collect();
    let on_stored = current.run_logits(&pillarize(&stored, &grid).unwrap()).unwrap();
    let on_unit = current.run_logits(&pillarize(&points, &grid).unwrap()).unwrap();
    let classes = current.meta().classes.clone();
    for (engine, logits) in [(&current, &on_stored), (&legacy, &on_stored), (&unit, &on_unit)] {
        let (map, _) = engine.infer_points(&points).unwrap();
        let expected = LocalMap::from_logits(grid, classes.clone(), logits).unwrap();
        assert_eq!(map.labels(), expected.labels());
    }
    let max_diff = on_stored.iter().zip(&on_unit).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(max_diff > 1e-3, "the feature scale must change the logits, max diff {max_diff}");

    // A model with a ground level: each frame's ground returns are brought to it, so a sensor
    // of half the gain gives the same map; the features are the sweep's times 255 x level /
    // its ground median.
    let mut levelled = current.meta().clone();
    levelled.intensity = IntensitySpec::reflectivity(255.0).with_ground_level(0.047);
    let levelled = Engine::builder(with_meta(&levelled, "levelled.onnx")).commit().unwrap();
    let dim: Vec<Point> = points.iter().map(|p| Point { intensity: p.intensity * 0.5, ..*p }).collect();
    let (on_points, _) = levelled.infer_points(&points).unwrap();
    let (on_dim, _) = levelled.infer_points(&dim).unwrap();
    assert_eq!(on_points.labels(), on_dim.labels());
    let max_points = current.meta().sweeps.max_points as usize;
    let median = intensity::ground_median(&fit_to_budget(&points, &grid, max_points).0).unwrap();
    assert!((0.01..0.2).contains(&median), "the nuScenes road's level: {median}");
    let factor = 255.0 * (0.047 / median);
    let by_hand: Vec<Point> =
        points.iter().map(|p| Point { intensity: p.intensity * factor, ..*p }).collect();
    let on_levelled = current.run_logits(&pillarize(&by_hand, &grid).unwrap()).unwrap();
    let expected = LocalMap::from_logits(grid, classes.clone(), &on_levelled).unwrap();
    assert_eq!(on_points.labels(), expected.labels());
    let max_diff = on_stored.iter().zip(&on_levelled).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(max_diff > 1e-3, "the ground level must change the logits, max diff {max_diff}");

    // A file of version 2 or later without the key is refused, saying how to fix it.
    let mut proto = load_proto(&models.fp32);
    rewrite::set_metadata(&mut proto, current.meta());
    proto.metadata_props.retain(|p| p.key != "lidar2map.intensity");
    let path = save_proto(&proto, &dir.path().join("v2-without-intensity.onnx"));
    let e = Engine::builder(&path).commit().unwrap_err();
    assert_eq!(e.code(), ErrorCode::ModelMismatch, "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("v2-without-intensity.onnx")
            && msg.contains("lidar2map.intensity")
            && msg.contains("re-export"),
        "{msg}"
    );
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

/// The first Argoverse 2 sweep, as stored (ego frame, 99,229 points).
fn av2_points_in_ego() -> Vec<Point> {
    let dir = shared_dir().join("data/av2-7fab2350/sensors/lidar");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    read_points(&files[0], PointFormat::Av2Feather).unwrap().points
}

fn out_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("engine-e2e");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn nuscenes_sample_end_to_end() {
    let (_dir, models) = export();
    let engine = Engine::builder(&models.fp32).with_threads(2).commit().unwrap();
    let points = nuscenes_points_in_ego();
    let (map, timings) = engine.infer_points(&points).unwrap();

    let grid = engine.meta().grid;
    assert_eq!((map.rows(), map.cols()), (grid.rows(), grid.cols()));
    assert_eq!(map.class_names(), map_classes().as_slice());
    let stats = timings.stats;
    assert_eq!(stats.points_given, points.len());
    assert_eq!(stats.points_trimmed, 0, "one sweep is under the 81,920-point budget");
    let p = stats.pillarization;
    assert_eq!(p.points_in, points.len());
    assert_eq!(p.kept + p.dropped_outside_grid + p.dropped_non_finite, p.points_in);
    assert!(p.kept > 15_000 && p.dropped_outside_grid > 1_000, "{p:?}");
    assert!(stats.pillars > 1_000 && stats.pillars < p.kept, "{stats:?}");
    assert!(timings.run > timings.softmax_argmax, "{timings:?}");
    assert!(timings.session_run > Duration::ZERO && timings.session_run <= timings.run, "{timings:?}");
    assert_eq!(timings.total(), timings.pillarize + timings.run + timings.softmax_argmax);

    // The map is the softmax / argmax of the bare run on the same pillars.
    let pillars = pillarize(&for_model(&engine, &points), &grid).unwrap();
    assert_eq!(pillars.num_pillars, stats.pillars);
    let logits = engine.run_logits(&pillars).unwrap();
    assert_eq!(LocalMap::from_logits(grid, map_classes(), &logits).unwrap(), map);
    assert_eq!(engine.infer_pillars(&pillars).unwrap(), map);
    let cells = grid.cells();
    for cell in (0..cells).step_by(101) {
        let probs: Vec<f32> = (0..4).map(|c| map.probabilities()[c * cells + cell]).collect();
        assert!((probs.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let best = (0..4).fold(0, |b, c| if probs[c] > probs[b] { c } else { b });
        assert_eq!(map.labels()[cell] as usize, best);
    }

    // Pictures for people and programs.
    let out = out_dir();
    let picture = out.join("nuscenes-local-map.png");
    render_local_map(&map, Some(&points)).save_png(&picture).unwrap();
    assert!(std::fs::metadata(&picture).unwrap().len() > 5_000);
    let labels = out.join("nuscenes-labels.png");
    write_labels_png(&map, &labels).unwrap();
    let (rows, cols, read_back) = read_labels_png(&labels).unwrap();
    assert_eq!((rows, cols), (grid.rows(), grid.cols()));
    assert_eq!(read_back, map.labels());
    println!("pictures in {}", out.display());
}

/// The point budget on a real 64-beam sweep (99,229 points, stored in firing order): points
/// outside the grid do not count against it, and what it keeps covers every direction. The
/// reference rule (the first 81,920 points as stored) lost 30-60 % of the in-grid points of
/// four of twelve 30-degree sectors of this sweep.
#[test]
fn av2_sweep_over_the_point_budget_keeps_every_direction() {
    let (_dir, models) = export();
    let engine = Engine::builder(&models.fp32).with_threads(2).commit().unwrap();
    let points = av2_points_in_ego();
    assert_eq!(points.len(), 99_229);
    let grid = engine.meta().grid;
    let budget = engine.meta().sweeps.max_points as usize;
    assert!(points.len() > budget);
    let inside: Vec<Point> =
        points.iter().filter(|p| grid.cell_of(p.x_m, p.y_m, p.z_m).is_some()).copied().collect();
    let (map, timings) = engine.infer_points(&points).unwrap();
    let stats = timings.stats;
    assert_eq!(stats.points_cropped, points.len() - inside.len());
    assert_eq!(stats.points_trimmed, inside.len().saturating_sub(budget));
    assert_eq!(stats.pillarization.points_in, inside.len().min(budget));
    assert_eq!(stats.pillarization.dropped_outside_grid, 0);
    // The engine runs exactly on what `fit_to_budget` keeps.
    let (kept, _) = fit_to_budget(&points, &grid, budget);
    let pillars = pillarize(&for_model(&engine, &kept), &grid).unwrap();
    assert_eq!(engine.infer_pillars(&pillars).unwrap(), map);
    // Every 30-degree sector keeps at least 90 % of the overall share.
    let sector = |p: &Point| (((p.y_m.atan2(p.x_m).to_degrees() + 180.0) / 30.0) as usize).min(11);
    let (mut all, mut got) = ([0usize; 12], [0usize; 12]);
    inside.iter().for_each(|p| all[sector(p)] += 1);
    kept.iter().for_each(|p| got[sector(p)] += 1);
    let share = kept.len() as f64 / inside.len() as f64;
    for s in 0..12 {
        let r = got[s] as f64 / all[s].max(1) as f64;
        assert!(r >= 0.9 * share, "sector {s}: kept {} of {} ({r:.2}, overall {share:.2})", got[s], all[s]);
    }
}

/// FP16 I/O and weights against FP32 on real frames. The untrained student's logits reach the
/// hundreds (unnormalised inputs, untrained batch norm), where f16 steps are 0.25 to 0.5, so
/// the bounds are relative: logits within 0.5 % of their range, probabilities within 1e-3 on
/// average, and nearly every cell with the same label.
#[test]
fn fp32_and_fp16_engines_agree_on_real_frames() {
    let (_dir, models) = export();
    let e32 = Engine::builder(&models.fp32).with_threads(2).commit().unwrap();
    let e16 = Engine::builder(&models.fp16).with_threads(2).commit().unwrap();
    for (name, points) in [("nuscenes", nuscenes_points_in_ego()), ("av2", av2_points_in_ego())] {
        let (a, _) = e32.infer_points(&points).unwrap();
        let (b, _) = e16.infer_points(&points).unwrap();
        let grid = e32.meta().grid;
        let (kept, _) = fit_to_budget(&points, &grid, e32.meta().sweeps.max_points as usize);
        let pillars = pillarize(&for_model(&e32, &kept), &grid).unwrap();
        let la = e32.run_logits(&pillars).unwrap();
        let lb = e16.run_logits(&pillars).unwrap();
        let range = la.iter().fold(0f32, |m, v| m.max(v.abs()));
        let logit_diff = la.iter().zip(&lb).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        let prob_diffs: Vec<f32> =
            a.probabilities().iter().zip(b.probabilities()).map(|(x, y)| (x - y).abs()).collect();
        let prob_max = prob_diffs.iter().fold(0f32, |m, v| m.max(*v));
        let prob_mean = prob_diffs.iter().sum::<f32>() / prob_diffs.len() as f32;
        let same = a.labels().iter().zip(b.labels()).filter(|(x, y)| x == y).count() as f64
            / a.labels().len() as f64;
        println!(
            "{name}: max |logit| {range:.1}, max logit diff {logit_diff:.3} ({:.3} % of range), \
             prob diff mean {prob_mean:.2e} max {prob_max:.3}, same label {same:.4}",
            100.0 * logit_diff / range.max(1e-6)
        );
        assert!(logit_diff < 0.005 * range.max(1.0), "{name}: logits differ by {logit_diff} (range {range})");
        assert!(prob_mean < 1e-3, "{name}: probabilities differ by {prob_mean} on average");
        assert!(same > 0.995, "{name}: only {same} of the labels agree");
    }
}

/// An FP16 session converts the features into a buffer it keeps from frame to frame: each
/// frame gives exactly the logits of a fresh engine, whether a larger or a smaller frame came
/// before it.
#[test]
fn fp16_features_buffer_kept_between_frames_changes_no_result() {
    let (_dir, models) = export();
    let probe = Engine::builder(&models.fp16).commit().unwrap();
    let grid = probe.meta().grid;
    let frames = [nuscenes_points_in_ego(), av2_points_in_ego()].map(|points| {
        let (kept, _) = fit_to_budget(&points, &grid, probe.meta().sweeps.max_points as usize);
        pillarize(&for_model(&probe, &kept), &grid).unwrap()
    });
    assert_ne!(frames[0].num_points(), frames[1].num_points());
    let fresh: Vec<Vec<f32>> = frames
        .iter()
        .map(|p| Engine::builder(&models.fp16).with_threads(1).commit().unwrap().run_logits(p).unwrap())
        .collect();
    let engine = Engine::builder(&models.fp16).with_threads(1).commit().unwrap();
    for i in [1, 0, 1, 0, 0] {
        let logits = engine.run_logits(&frames[i]).unwrap();
        assert!(logits == fresh[i], "frame {i} after others differs from a fresh engine's");
    }

    // The frame path pillarizes straight to f16: the same logits as f32 pillars converted.
    let points = nuscenes_points_in_ego();
    let (map, _) = engine.infer_points(&points).unwrap();
    assert_eq!(map, LocalMap::from_logits(grid, map_classes(), &fresh[0]).unwrap());
    let f16_pillars = Pillarizer::new(grid)
        .unwrap()
        .with_feature_precision(Precision::Fp16)
        .run(&for_model(&engine, &points))
        .unwrap()
        .clone();
    assert!(f16_pillars.features.is_empty() && !f16_pillars.features_f16.is_empty());
    assert!(engine.run_logits(&f16_pillars).unwrap() == fresh[0]);
    // An FP32 model refuses f16 features, naming them.
    let fp32 = Engine::builder(&models.fp32).commit().unwrap();
    let e = fp32.run_logits(&f16_pillars).unwrap_err();
    assert_eq!(e.code(), ErrorCode::InvalidArgument);
    assert!(e.to_string().contains("f16 point features for an FP32 model"), "{e}");
}

/// One engine shared by several threads gives exactly what a one-session engine gives.
#[test]
fn one_engine_shared_by_threads_equals_single_thread() {
    let (_dir, models) = export();
    let frames = std::sync::Arc::new([nuscenes_points_in_ego(), av2_points_in_ego()]);
    let single = Engine::builder(&models.fp32).with_threads(1).commit().unwrap();
    let expected: Vec<LocalMap> = frames.iter().map(|f| single.infer_points(f).unwrap().0).collect();
    let shared =
        std::sync::Arc::new(Engine::builder(&models.fp32).with_threads(1).with_sessions(3).commit().unwrap());
    assert_eq!(shared.sessions(), 3);
    let handles: Vec<_> = (0..6)
        .map(|t| {
            let (engine, frames) = (shared.clone(), frames.clone());
            std::thread::spawn(move || {
                (0..3)
                    .map(|k| (t + k) % 2)
                    .map(|i| (i, engine.infer_points(&frames[i]).unwrap().0))
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for h in handles {
        for (i, map) in h.join().unwrap() {
            assert_eq!(map, expected[i], "frame {i}");
        }
    }
}
