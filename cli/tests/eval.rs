//! `lidar2map eval` and `lidar2map map` on real data as a user runs them: the Argoverse 2 log
//! in `../shared/data`, a generated nuScenes-layout dataset, an untrained exported model in
//! real ONNX Runtime; and the typed errors of bad input (each naming the missing file).

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{lidar2map, shared_dir, text};

const CLASSES: [&str; 3] = ["divider", "ped_crossing", "boundary"];

/// A folder under Cargo's per-target temporary directory, emptied.
fn fresh_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("eval-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The untrained `cpu_demo` student, exported once per test run by `lidar2map export`.
fn model() -> &'static Path {
    static MODEL: OnceLock<PathBuf> = OnceLock::new();
    MODEL.get_or_init(|| {
        let dir = fresh_dir("model");
        let out = lidar2map(
            &["export", "--preset", "cpu_demo", "--untrained", "--out", dir.to_str().unwrap()],
            &[],
        );
        assert!(out.status.success(), "export failed: {:?}", text(&out));
        dir.join("student.fp32.onnx")
    })
}

/// A small generated nuScenes-layout dataset (2 scenes, no cameras), written once.
fn nuscenes() -> &'static Path {
    static DATA: OnceLock<PathBuf> = OnceLock::new();
    DATA.get_or_init(|| {
        let dir = fresh_dir("nuscenes");
        let out = lidar2map(
            &[
                "generate",
                "--out",
                dir.to_str().unwrap(),
                "--scenes",
                "2",
                "--duration",
                "1.5",
                "--cameras",
                "0",
                "--towns",
                "1",
                "--traffic",
                "2",
                "--pedestrians",
                "2",
                "--quiet",
            ],
            &[],
        );
        assert!(out.status.success(), "generate failed: {:?}", text(&out));
        dir
    })
}

fn av2_log() -> PathBuf {
    shared_dir().join("data/av2-7fab2350")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        let target = to.join(path.file_name().unwrap());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else {
            std::fs::copy(&path, &target).unwrap();
        }
    }
}

fn eval_json(data: &Path, extra: &[&str]) -> serde_json::Value {
    let args =
        [&["eval", "--model", model().to_str().unwrap(), "--data", data.to_str().unwrap(), "--json"], extra]
            .concat();
    let out = lidar2map(&args, &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "eval failed:\n{stdout}\n{stderr}");
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("not JSON ({e}):\n{stdout}"))
}

fn check_iou_object(iou: &serde_json::Value) {
    let object = iou.as_object().unwrap_or_else(|| panic!("iou is not an object: {iou}"));
    let keys: Vec<&str> = object.keys().map(String::as_str).collect();
    assert_eq!(keys.len(), 3, "{iou}");
    for class in CLASSES {
        let v = &object[class];
        assert!(v.is_null() || v.as_f64().is_some_and(|x| (0.0..=1.0).contains(&x)), "{class}: {v}");
    }
}

/// Runs `lidar2map ARGS`, expects a failure, returns standard error.
fn fails(args: &[&str]) -> String {
    let out = lidar2map(args, &[]);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success(), "{args:?} succeeded:\n{stdout}");
    assert!(stderr.starts_with("lidar2map: error ["), "{stderr}");
    stderr
}

#[test]
fn eval_scores_the_two_real_av2_sweeps() {
    let log = av2_log();
    let v = eval_json(&log, &[]);
    assert_eq!(v["dataset"], "Argoverse 2, 1 log", "{v}");
    let scenes = v["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 1, "{v}");
    assert_eq!(scenes[0]["scene"], "7fab2350-7eaf-3b7e-a39d-6937a4c1bede", "{v}");
    assert_eq!(scenes[0]["frames"], 2, "{v}");
    check_iou_object(&scenes[0]["iou"]);
    assert!(scenes[0]["miou"].as_f64().is_some_and(|m| (0.0..=1.0).contains(&m)), "{v}");
    assert_eq!(v["pooled"]["frames"], 2, "{v}");
    check_iou_object(&v["pooled"]["iou"]);
    // The log's map has dividers and drivable area within the grid: those classes have a union.
    assert!(v["pooled"]["iou"]["boundary"].is_number(), "{v}");

    // The table, and the pictures with --frames.
    let frames = fresh_dir("av2-frames");
    let out = lidar2map(
        &[
            "eval",
            "--model",
            model().to_str().unwrap(),
            "--data",
            log.to_str().unwrap(),
            "--frames",
            frames.to_str().unwrap(),
            "--threads",
            "1",
        ],
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(
        stdout.contains("pooled") && stdout.contains("7fab2350") && stdout.contains("ped_crossing"),
        "{stdout}"
    );
    let scene_dir = frames.join("7fab2350-7eaf-3b7e-a39d-6937a4c1bede");
    for f in ["000.pred.png", "000.truth.png", "000.png", "001.png", "001.pred.png"] {
        assert!(scene_dir.join(f).is_file(), "{f} missing in {}", scene_dir.display());
    }

    let e = fails(&[
        "eval",
        "--model",
        model().to_str().unwrap(),
        "--data",
        log.to_str().unwrap(),
        "--scenes",
        "nope",
    ]);
    assert!(e.contains("\"nope\"") && e.contains("7fab2350-7eaf-3b7e-a39d-6937a4c1bede"), "{e}");
}

#[test]
fn eval_scores_a_generated_nuscenes_dataset_per_scene_and_pooled() {
    let data = nuscenes();
    let v = eval_json(data, &["--threads", "1"]);
    assert!(v["dataset"].as_str().unwrap().starts_with("nuScenes v1.0-synth, 2 scenes"), "{v}");
    let scenes = v["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 2, "{v}");
    let mut frames = 0;
    for s in scenes {
        check_iou_object(&s["iou"]);
        frames += s["frames"].as_u64().unwrap();
    }
    assert!(frames >= 4, "{v}");
    assert_eq!(v["pooled"]["frames"].as_u64(), Some(frames), "{v}");
    check_iou_object(&v["pooled"]["iou"]);
    // Every synthetic keyframe is on a road: the boundary class has a union.
    assert!(v["pooled"]["iou"]["boundary"].is_number(), "{v}");
    // One scene chosen by name.
    let first = scenes[0]["scene"].as_str().unwrap().to_string();
    let one = eval_json(data, &["--scenes", &first]);
    assert_eq!(one["scenes"].as_array().unwrap().len(), 1, "{one}");
    assert_eq!(one["scenes"][0], scenes[0], "{one}");
}

#[test]
fn map_fuses_the_av2_log_into_a_global_map() {
    let out_dir = fresh_dir("av2-map");
    let out = lidar2map(
        &[
            "map",
            "--model",
            model().to_str().unwrap(),
            "--data",
            av2_log().to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
        ],
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("7fab2350-7eaf-3b7e-a39d-6937a4c1bede: 2 keyframes"), "{stdout}");
    for f in ["global_map.png", "global_vs_truth.png", "metrics.json"] {
        assert!(out_dir.join(f).is_file(), "{f} missing");
    }
    assert!(std::fs::read_dir(out_dir.join("map")).unwrap().next().is_some(), "map/ is empty");

    // Several scenes and no --scene: a typed error listing them.
    let e = fails(&[
        "map",
        "--model",
        model().to_str().unwrap(),
        "--data",
        nuscenes().to_str().unwrap(),
        "--out",
        out_dir.join("x").to_str().unwrap(),
    ]);
    assert!(e.contains("--scene") && e.contains("scene-"), "{e}");
}

#[test]
fn av2_log_without_calibration_is_lidar_only_and_refuses_a_camera_teacher() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log");
    copy_dir(&av2_log(), &log);
    std::fs::remove_dir_all(log.join("calibration")).unwrap();
    let v = eval_json(&log, &[]);
    assert_eq!(v["pooled"]["frames"], 2, "{v}");
    let run = dir.path().join("run");
    let e = fails(&[
        "train",
        "--data",
        log.to_str().unwrap(),
        "--preset",
        "cpu_demo",
        "--steps",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(e.contains("camera teacher needs cameras") && e.contains("CAM_FRONT"), "{e}");
    assert!(e.contains("egovehicle_SE3_sensor.feather") && e.contains("--cameras 0"), "{e}");
    // The shared log has calibration but no images: the error names the image folder.
    let e = fails(&[
        "train",
        "--data",
        av2_log().to_str().unwrap(),
        "--preset",
        "cpu_demo",
        "--steps",
        "1",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(e.contains("sensors/cameras/ring_front_center"), "{e}");
}

#[test]
fn av2_logs_missing_a_part_fail_naming_it() {
    type Break = fn(&Path);
    let cases: [(&str, Break, &[&str]); 4] = [
        (
            "no map archive",
            |log| {
                for e in std::fs::read_dir(log.join("map")).unwrap() {
                    let p = e.unwrap().path();
                    if p.file_name().unwrap().to_string_lossy().starts_with("log_map_archive_") {
                        std::fs::remove_file(p).unwrap();
                    }
                }
            },
            &["log_map_archive_*.json", "map"],
        ),
        (
            "no map folder",
            |log| std::fs::remove_dir_all(log.join("map")).unwrap(),
            &["map", "log_map_archive_"],
        ),
        (
            "no poses",
            |log| std::fs::remove_file(log.join("city_SE3_egovehicle.feather")).unwrap(),
            &["city_SE3_egovehicle.feather", "ego poses"],
        ),
        (
            "empty sensors/lidar",
            |log| {
                let lidar = log.join("sensors/lidar");
                std::fs::remove_dir_all(&lidar).unwrap();
                std::fs::create_dir_all(&lidar).unwrap();
            },
            &["sensors/lidar", "LiDAR sweeps"],
        ),
    ];
    for (what, break_it, expected) in cases {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("log");
        copy_dir(&av2_log(), &log);
        break_it(&log);
        for command in ["eval", "map"] {
            let mut args =
                vec![command, "--model", model().to_str().unwrap(), "--data", log.to_str().unwrap()];
            let out = dir.path().join("out");
            if command == "map" {
                args.extend(["--out", out.to_str().unwrap()]);
            }
            let e = fails(&args);
            for s in expected {
                assert!(e.contains(s), "{what} ({command}): {s:?} not in {e}");
            }
        }
    }
}

#[test]
fn nuscenes_table_naming_a_missing_lidar_file_fails_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    copy_dir(nuscenes(), &data);
    let lidar = data.join("samples/LIDAR_TOP");
    let victim = std::fs::read_dir(&lidar).unwrap().map(|e| e.unwrap().path()).min().unwrap();
    std::fs::remove_file(&victim).unwrap();
    let name = victim.file_name().unwrap().to_str().unwrap();
    let e = fails(&["eval", "--model", model().to_str().unwrap(), "--data", data.to_str().unwrap()]);
    assert!(e.contains(name) && e.contains("sample_data.json") && e.contains("LiDAR file missing"), "{e}");
}

#[test]
fn an_unknown_layout_fails_naming_the_folder_and_both_layouts() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("readme.txt"), b"not a dataset").unwrap();
    let e = fails(&["eval", "--model", model().to_str().unwrap(), "--data", dir.path().to_str().unwrap()]);
    assert!(e.contains(&dir.path().display().to_string()) && e.contains("not a dataset"), "{e}");
    assert!(e.contains("v1.0-*") && e.contains("city_SE3_egovehicle.feather"), "{e}");
    let absent = dir.path().join("absent");
    let e = fails(&[
        "map",
        "--model",
        model().to_str().unwrap(),
        "--data",
        absent.to_str().unwrap(),
        "--out",
        "x",
    ]);
    assert!(e.contains("absent"), "{e}");
}

#[test]
fn train_lidar_only_and_int8_export_on_the_av2_log() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let args = ["--preset", "cpu_demo", "--cameras", "0", "--steps", "1", "--val-every", "1"];
    let out = lidar2map(
        &[&["train", "--data", av2_log().to_str().unwrap(), "--out", run.to_str().unwrap()], &args[..]]
            .concat(),
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("frames of Argoverse 2, 1 log"), "{stdout}");
    // The run's record has no nuScenes version, and export --int8 calibrates on it.
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("dataset.json")).unwrap()).unwrap();
    assert!(record.get("version").is_none(), "{record}");
    let models = dir.path().join("models");
    let out = lidar2map(
        &[
            "export",
            "--run",
            run.to_str().unwrap(),
            "--out",
            models.to_str().unwrap(),
            "--int8",
            "--calibration-frames",
            "2",
        ],
        &[],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(models.join("student.int8.onnx").is_file(), "{stdout}");
}
