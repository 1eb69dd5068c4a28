//! `lidar2map bench` as a user runs it: a real untrained export, the real binary, the real
//! Python baseline. No timing thresholds: speed is what the bench shows, not what a test asserts.

use std::path::Path;
use std::process::Command;

use lidar2map::pillars::{pillarize, NUM_POINT_FEATURES};
use lidar2map::points::{read_points, Point, PointFormat};
use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::verify::{self, NpyArray, NpyData};

mod common;
use common::{lidar2map, nuscenes_sweep, text};

/// `lidar2map export --preset cpu_small --untrained --out DIR`: FP32 and FP16 (and INT8 when
/// the exporter writes it untrained) in `dir`.
fn export_untrained(dir: &Path) {
    let out =
        lidar2map(&["export", "--preset", "cpu_small", "--untrained", "--out", dir.to_str().unwrap()], &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    for p in ["fp32", "fp16"] {
        assert!(dir.join(format!("student.{p}.onnx")).is_file(), "no {p} export in {}", dir.display());
    }
}

/// Runs `bench` with `args` (two timed frames after one warm-up, one thread) and returns its
/// stdout, which must be a success.
fn bench(args: &[&str]) -> String {
    let mut all = vec!["bench", "--frames", "2", "--warmup", "1", "--threads", "1"];
    all.extend_from_slice(args);
    let out = lidar2map(&all, &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "bench {args:?} failed:\n{stdout}\n{stderr}");
    stdout
}

fn json(stdout: &str) -> serde_json::Value {
    serde_json::from_str(stdout).unwrap_or_else(|e| panic!("not one JSON object ({e}):\n{stdout}"))
}

fn positive(v: &serde_json::Value, what: &str) -> f64 {
    let x = v.as_f64().unwrap_or_else(|| panic!("{what}: not a number: {v}"));
    assert!(x.is_finite() && x > 0.0, "{what}: {x}");
    x
}

#[test]
fn all_precisions_lists_each_file_beside_the_model_and_the_fastest() {
    let dir = tempfile::tempdir().unwrap();
    export_untrained(dir.path());
    let model = dir.path().join("student.fp32.onnx");
    let v = json(&bench(&["--model", model.to_str().unwrap(), "--all-precisions", "--json"]));
    let reports = v["reports"].as_array().expect("reports");
    let precisions: Vec<&str> = reports.iter().map(|r| r["precision"].as_str().unwrap()).collect();
    let expected: Vec<&str> = ["fp32", "fp16", "int8"]
        .into_iter()
        .filter(|p| dir.path().join(format!("student.{p}.onnx")).is_file())
        .collect();
    assert_eq!(precisions, expected);
    let mut best = ("", 0.0);
    for r in reports {
        let p = r["precision"].as_str().unwrap();
        assert!(r["model"].as_str().unwrap().ends_with(&format!("student.{p}.onnx")), "{r}");
        assert_eq!(r["frames"], 2);
        assert_eq!(r["phases"], serde_json::json!(["sdk", "bare"]), "{p}");
        let fps = positive(&r["fps"], "fps");
        positive(&r["median_s"]["session_run"], "session_run");
        positive(&r["median_s"]["bare_session_run"], "bare_session_run");
        positive(&r["sdk_overhead_ratio"], "sdk_overhead_ratio");
        assert!(r["python_baseline"].is_null(), "{p}: no --python-baseline given");
        if fps > best.1 {
            best = (p, fps);
        }
    }
    assert_eq!(v["fastest"], best.0, "{v}");
    assert_eq!(v["fastest_fps"].as_f64(), Some(best.1));

    // The table: one row per precision and the verdict.
    let stdout = bench(&["--model", dir.path().to_str().unwrap(), "--all-precisions", "--no-bare"]);
    for needle in ["precision", "Session::run", "SDK overhead", "\nfp32 ", "\nfp16 ", "fastest    "] {
        assert!(stdout.contains(needle), "missing {needle:?} in:\n{stdout}");
    }
    assert!(!stdout.contains("bare run"), "--no-bare:\n{stdout}");
}

#[test]
fn python_baseline_prints_a_ratio_over_the_same_work() {
    let dir = tempfile::tempdir().unwrap();
    export_untrained(dir.path());
    let sweep = nuscenes_sweep();
    for p in ["fp32", "fp16"] {
        let model = dir.path().join(format!("student.{p}.onnx"));
        let model = model.to_str().unwrap();
        let args = ["--model", model, "--points", sweep.to_str().unwrap(), "--python-baseline", "--no-bare"];
        let v = json(&bench(&[&args[..], &["--json"]].concat()));
        assert_eq!(v["phases"], serde_json::json!(["sdk", "python"]));
        assert!(v["median_s"]["bare_session_run"].is_null());
        let python = &v["python_baseline"];
        assert_eq!(python["same_work"], true, "{p}: {python}");
        assert_eq!(python["cells_equal"], true, "{p}: {python}");
        assert_eq!(python["points_fed"], v["points_fed"], "{p}");
        let diff = python["features_max_abs_diff"].as_f64().unwrap();
        assert!(diff <= 1e-4, "{p}: features differ by {diff}");
        assert_eq!(python["onnxruntime"], "1.31.1");
        let python_fps = positive(&python["fps"], "python fps");
        let ratio = positive(&v["sdk_vs_python_ratio"], "ratio");
        let infer_fps = positive(&v["infer_fps"], "infer_fps");
        assert!(
            (ratio - infer_fps / python_fps).abs() <= 1e-9 * ratio,
            "{ratio} vs {infer_fps} / {python_fps}"
        );

        let stdout = bench(&args);
        for needle in ["Python baseline ", "SDK ÷ Python ", "same work: "] {
            assert!(stdout.contains(needle), "{p}: missing {needle:?} in:\n{stdout}");
        }
    }
}

/// The script's numpy features, point for point, against the SDK's pillarization, on the
/// nuScenes sample plus points on every edge of the grid and with non-finite channels.
#[test]
fn python_features_equal_the_sdks() {
    let dir = tempfile::tempdir().unwrap();
    export_untrained(dir.path());
    let model = dir.path().join("student.fp32.onnx");
    // The preset's grid; the script reads it from the model's metadata.
    let g = StudentConfig::cpu_small().grid;
    let mut cloud = read_points(nuscenes_sweep(), PointFormat::NuScenesBin).unwrap().points;
    let edge = |x_m: f32, y_m: f32, z_m: f32| Point { x_m, y_m, z_m, intensity: 7.0, time_lag_s: 0.05 };
    cloud.extend([
        edge(g.x_min_m, g.y_min_m, g.z_min_m), // kept: lower bounds are inclusive
        edge(g.x_max_m, 0.0, 0.0),             // dropped: upper bounds are exclusive
        edge(0.0, g.y_max_m, 0.0),             // dropped
        edge(0.0, 0.0, g.z_max_m),             // dropped
        edge(g.x_max_m - 1e-3, g.y_max_m - 1e-3, 0.0), // kept, last cell
        edge(g.x_min_m + g.resolution_m, 0.0, 0.0), // kept, on a cell edge
        edge(f32::NAN, 0.0, 0.0),              // dropped: non-finite
        Point { intensity: f32::INFINITY, ..edge(0.0, 0.0, 0.0) },
        Point { time_lag_s: f32::NAN, ..edge(0.0, 0.0, 0.0) },
    ]);
    let sdk = pillarize(&cloud, &g).unwrap();
    assert!(sdk.stats.dropped_non_finite == 3 && sdk.stats.dropped_outside_grid > 3, "{:?}", sdk.stats);

    let cloud_npy = dir.path().join("cloud.npy");
    let flat = cloud.iter().flat_map(|p| [p.x_m, p.y_m, p.z_m, p.intensity, p.time_lag_s]).collect();
    NpyArray { shape: vec![cloud.len(), 5], data: NpyData::F32(flat) }.write(&cloud_npy).unwrap();
    let (features_npy, cells_npy) = (dir.path().join("features.npy"), dir.path().join("cells.npy"));
    let python = verify::python().unwrap_or_else(|e| panic!("{e}"));
    let script = verify::repo_root().join("tests/python/bench_baseline.py");
    let out = Command::new(python)
        .arg(&script)
        .arg(&model)
        .arg("--points")
        .arg(&cloud_npy)
        .args(["--frames", "0"])
        .arg("--features-out")
        .arg(&features_npy)
        .arg("--cells-out")
        .arg(&cells_npy)
        .output()
        .unwrap();
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");

    let features = NpyArray::read(&features_npy).unwrap();
    assert_eq!(features.shape, [sdk.num_points(), NUM_POINT_FEATURES]);
    let cells = NpyArray::read(&cells_npy).unwrap();
    assert_eq!(cells.data, NpyData::I64(sdk.cell_index.clone()), "cell indices differ");
    let mut worst = (0.0f32, 0usize);
    for (i, (a, b)) in features.to_f32().iter().zip(&sdk.features).enumerate() {
        let d = (a - b).abs();
        // A NaN difference is the worst of all.
        if d > worst.0 || d.is_nan() {
            worst = (d, i);
        }
    }
    let (row, col) = (worst.1 / NUM_POINT_FEATURES, worst.1 % NUM_POINT_FEATURES);
    assert!(worst.0 <= 1e-4, "point {row} feature {col}: numpy and the SDK differ by {}", worst.0);
    let v = json(stdout.lines().last().unwrap());
    assert_eq!(v["points_fed"], sdk.num_points());
    assert_eq!(v["pillars"], sdk.num_pillars);
}

/// Bad input: a non-zero exit and one line naming the problem.
#[test]
fn bad_input_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let models = dir.path().join("models");
    export_untrained(&models);
    let model = models.join("student.fp32.onnx");
    let (model, empty) = (model.to_str().unwrap(), empty.to_str().unwrap());
    let missing_python = [("LIDAR2MAP_PYTHON", "/no/such/python")];
    // (arguments, environment, what the message must name)
    type Case<'a> = (Vec<&'a str>, &'a [(&'a str, &'a str)], &'a str);
    let cases: Vec<Case<'_>> = vec![
        (
            vec!["--model", empty, "--all-precisions", "--frames", "1"],
            &[],
            "student.fp32.onnx, student.fp16.onnx, student.int8.onnx",
        ),
        (vec!["--model", model, "--frames", "0"], &[], "--frames"),
        (vec!["--model", model, "--threads", "0", "--frames", "1"], &[], "--threads"),
        (vec!["--model", model, "--python-baseline", "--frames", "1"], &missing_python, "/no/such/python"),
    ];
    for (args, env, needle) in cases {
        let out = lidar2map(&[&["bench", "--warmup", "0"][..], &args].concat(), env);
        let (stdout, stderr) = text(&out);
        assert!(!out.status.success(), "{args:?} succeeded:\n{stdout}");
        assert!(stderr.contains(needle) && stderr.starts_with("lidar2map: error"), "{args:?}:\n{stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}:\n{stderr}");
    }
}
