//! `lidar2map infer` as a user runs it: real model export, real sweeps, exit codes, messages.

use std::process::Output;

use lidar2map_export::model::StudentConfig;
use lidar2map_export::onnx::export_untrained;

mod common;
use common::{lidar2map, nuscenes_sweep, text};

/// nuScenes `lidar2ego` of the sample, row-major (from its info.json).
const LIDAR2EGO: &str = "0.0020332718268036842,0.9997040629386902,0.024241721257567406,0.9437130093574524,\
-0.9999805092811584,0.0021756570786237717,-0.00584863917902112,0.0,\
-0.005899650044739246,-0.02422935888171196,0.9996890425682068,1.8402299880981445,0,0,0,1";

/// nuScenes `ego2global` of the sample, row-major (from its info.json).
const EGO2GLOBAL: &str = "-0.345552921295166,0.9382579922676086,0.016282515600323677,411.3039245605469,\
-0.9383381009101868,-0.34528031945228577,-0.01740977168083191,1180.890380859375,\
-0.010712824761867523,-0.021294502541422844,0.9997158646583557,0.0,0,0,0,1";

fn infer(args: &[&str], env: &[(&str, &str)]) -> Output {
    lidar2map(&[&["infer"], args].concat(), env)
}

#[test]
fn infer_writes_the_picture_and_labels_and_reports_each_stage() {
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&StudentConfig::cpu_small(), 3, dir.path()).unwrap();
    let (map, labels) = (dir.path().join("map.png"), dir.path().join("labels.png"));
    let sweep = nuscenes_sweep();
    let out = infer(
        &[
            "--model",
            models.fp32.to_str().unwrap(),
            "--points",
            sweep.to_str().unwrap(),
            "--format",
            "nuscenes",
            "--ego-from-sensor",
            LIDAR2EGO,
            "--out",
            map.to_str().unwrap(),
            "--labels",
            labels.to_str().unwrap(),
            "--threads",
            "2",
        ],
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    for needle in
        ["points: read 34688, dropped ", "pillars: ", "time: load ", "pillarize ", "run ", "softmax/argmax "]
    {
        assert!(stdout.contains(needle), "missing {needle:?} in:\n{stdout}");
    }
    assert!(!stdout.contains("note:"), "the transform was given:\n{stdout}");
    let png = std::fs::read(&map).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let (rows, cols, values) = lidar2map::render::read_labels_png(&labels).unwrap();
    assert_eq!((rows, cols), (100, 200));
    assert!(values.iter().all(|&v| v < 4));
}

/// A model with a ground level (the edge student's): `infer` says what the sweep's ground was
/// and what it was brought to.
#[test]
fn infer_reports_the_ground_level_of_a_levelled_model() {
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&StudentConfig::edge(), 3, dir.path()).unwrap();
    let map = dir.path().join("map.png");
    let sweep = nuscenes_sweep();
    let args = ["--model", models.fp16.to_str().unwrap(), "--points", sweep.to_str().unwrap()];
    let out =
        infer(&[&args[..], &["--ego-from-sensor", LIDAR2EGO, "--out", map.to_str().unwrap()]].concat(), &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains(", ground brought to 0.047"), "{stdout}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("intensity: ground level "))
        .unwrap_or_else(|| panic!("{stdout}"));
    // The nuScenes road: about 11 of 255.
    let median: f32 = line["intensity: ground level ".len()..].split(' ').next().unwrap().parse().unwrap();
    assert!((0.02..0.08).contains(&median), "{line}");
}

/// `--truth-geojson`: the nuScenes sample scored against the onenorth drivable area it lies in.
#[test]
fn truth_geojson_scores_the_boundary_against_the_drivable_area_contours() {
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&StudentConfig::cpu_small(), 3, dir.path()).unwrap();
    let map = dir.path().join("map.png");
    let geojson = common::shared_dir().join("data/maps/nuscenes_onenorth_drivable_area.json");
    let sweep = nuscenes_sweep();
    let out = infer(
        &[
            "--model",
            models.fp32.to_str().unwrap(),
            "--points",
            sweep.to_str().unwrap(),
            "--ego-from-sensor",
            LIDAR2EGO,
            "--world-from-ego",
            EGO2GLOBAL,
            "--truth-geojson",
            geojson.to_str().unwrap(),
            "--out",
            map.to_str().unwrap(),
        ],
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let line = stdout.lines().find(|l| l.starts_with("boundary IoU ")).unwrap_or_else(|| panic!("{stdout}"));
    let iou: f64 = line["boundary IoU ".len()..].split(' ').next().unwrap().parse().unwrap();
    assert!((0.0..=100.0).contains(&iou), "{line}");
    // The road edges on both sides of the ego are in the truth (see data_real_logs.rs).
    let cells: usize = line.split('(').nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!(cells > 500, "{line}");
    let picture = dir.path().join("map.vs_truth.png");
    assert_eq!(&std::fs::read(&picture).unwrap()[1..4], b"PNG");
    assert!(stdout.contains(&format!("wrote {}", picture.display())), "{stdout}");
}

/// Bad input: a non-zero exit and one line naming the problem, never a panic or backtrace.
#[test]
fn bad_input_is_one_line_and_a_non_zero_exit() {
    let dir = tempfile::tempdir().unwrap();
    let models = export_untrained(&StudentConfig::cpu_small(), 3, dir.path()).unwrap();
    let model = models.fp32.to_str().unwrap().to_string();
    let sweep = nuscenes_sweep().to_str().unwrap().to_string();
    let out_png = dir.path().join("x.png").to_str().unwrap().to_string();
    let not_a_model = sweep.clone();
    let missing_dir = dir.path().join("missing/x.png").to_str().unwrap().to_string();
    // (arguments, environment, what the message must name)
    type Case<'a> = (Vec<&'a str>, Vec<(&'a str, &'a str)>, &'a str);
    let cases: Vec<Case<'_>> = vec![
        (
            vec!["--model", "/no/such/model.onnx", "--points", &sweep, "--out", &out_png],
            vec![],
            "/no/such/model.onnx",
        ),
        (vec!["--model", &not_a_model, "--points", &sweep, "--out", &out_png], vec![], "cannot load it"),
        (
            vec!["--model", &model, "--points", "/no/such/points.pcd", "--out", &out_png],
            vec![],
            "/no/such/points.pcd",
        ),
        (
            vec!["--model", &model, "--points", &sweep, "--format", "xyz", "--out", &out_png],
            vec![],
            "unknown point format",
        ),
        (
            vec!["--model", &model, "--points", &sweep, "--ego-from-sensor", "1,2", "--out", &out_png],
            vec![],
            "x,y,z,yaw_deg",
        ),
        (vec!["--model", &model, "--points", &sweep, "--out", &missing_dir], vec![], "missing/x.png"),
        (
            vec!["--model", &model, "--points", &sweep, "--truth-geojson", &sweep, "--out", &out_png],
            vec![],
            "needs --world-from-ego",
        ),
        (
            vec!["--model", &model, "--points", &sweep, "--world-from-ego", "0,0,0,0", "--out", &out_png],
            vec![],
            "for --truth-geojson",
        ),
        (
            vec![
                "--model",
                &model,
                "--points",
                &sweep,
                "--truth-geojson",
                "/no/such/area.json",
                "--world-from-ego",
                "0,0,0,0",
                "--out",
                &out_png,
            ],
            vec![],
            "/no/such/area.json",
        ),
        (vec!["--model", &model, "--points", &sweep, "--threads", "0", "--out", &out_png], vec![], "threads"),
        (
            vec!["--model", &model, "--points", &sweep, "--out", &out_png],
            vec![("ORT_DYLIB_PATH", "/no/such/libonnxruntime.so.1.31.1")],
            "/no/such/libonnxruntime.so.1.31.1 (ORT_DYLIB_PATH): not found",
        ),
    ];
    for (args, env, needle) in cases {
        let out = infer(&args, &env);
        let (_, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{args:?}: more than one line:\n{stderr}");
        assert!(stderr.starts_with("lidar2map: error ["), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: missing {needle:?} in {stderr}");
        assert!(!stderr.contains("panicked") && !stderr.contains("backtrace"), "{args:?}: {stderr}");
    }
}
