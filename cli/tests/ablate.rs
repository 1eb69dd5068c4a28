//! `lidar2map ablate --seeds` as a user runs it, on a small generated dataset with a camera:
//! the reports (`ablation.json` in the schema, the table, the bar chart), the teacher's
//! mIoU where one trains, read-back of finished runs, and typed errors for bad rows.

mod common;

use std::path::{Path, PathBuf};

use common::{lidar2map, text};

fn fresh_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ablate-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = lidar2map(args, &[]);
    let (stdout, stderr) = text(&out);
    (out.status.success(), stdout, stderr)
}

#[test]
fn ablate_runs_every_row_with_every_seed_and_reports_mean_and_std() {
    let data = fresh_dir("data");
    let (ok, stdout, stderr) = run(&[
        "generate",
        "--out",
        data.to_str().unwrap(),
        "--scenes",
        "2",
        "--duration",
        "1.5",
        "--cameras",
        "1",
        "--image-size",
        "176x64",
        "--quiet",
    ]);
    assert!(ok, "generate failed:\n{stdout}\n{stderr}");
    let out = fresh_dir("out");
    let args = [
        "ablate",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "2",
        "--seeds",
        "2",
        "--variants",
        "baseline,all:2",
    ];
    let (ok, stdout, stderr) = run(&args);
    assert!(ok, "ablate failed:\n{stdout}\n{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2, "{json}");
    for (row, (variant, layers)) in rows.iter().zip([("baseline", 3), ("all", 2)]) {
        assert_eq!(row["variant"], variant);
        assert_eq!(row["fpd_layers"], layers);
        assert_eq!(row["steps"], 2);
        let seeds: Vec<f64> =
            row["miou_per_seed"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(seeds.len(), 2);
        assert!(seeds.iter().all(|v| (0.0..=1.0).contains(v)), "{seeds:?}");
        let mean = (seeds[0] + seeds[1]) / 2.0;
        let std = (seeds[0] - seeds[1]).abs() / 2f64.sqrt();
        assert!((row["miou_mean"].as_f64().unwrap() - mean).abs() < 1e-12, "{row}");
        assert!((row["miou_std"].as_f64().unwrap() - std).abs() < 1e-12, "{row}");
    }
    assert!(rows[0]["teacher_miou_mean"].is_null(), "the baseline has no teacher");
    let teacher = rows[1]["teacher_miou_mean"].as_f64().expect("all trains a teacher");
    assert!((0.0..=1.0).contains(&teacher));
    assert!((rows[1]["paper_miou"].as_f64().unwrap() - 0.438).abs() < 1e-9, "Tab. 7, 2 layers");
    // The preset's seed (666) and the next.
    for seed in ["seed666", "seed667"] {
        assert!(out.join(format!("baseline_3l_{seed}/metrics.json")).is_file(), "{seed}");
    }
    let md = std::fs::read_to_string(out.join("ablation.md")).unwrap();
    assert!(md.contains("| baseline | 3 |") && md.contains(" ± "), "{md}");
    let png = std::fs::read(out.join("ablation.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    // Run again: the finished runs are read back, with the same numbers.
    let csv = out.join("all_2l_seed667/losses.csv");
    let before = std::fs::read_to_string(&csv).unwrap();
    let (ok, again, stderr) = run(&args);
    assert!(ok, "{again}\n{stderr}");
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), before);
    let json2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
    for k in 0..2 {
        assert_eq!(json2["rows"][k]["miou_per_seed"], json["rows"][k]["miou_per_seed"]);
        // The training time of the run, not the read-back's.
        // (serde_json parses floats to within an ulp, not exactly: compare to 1e-12.)
        let (a, b) = (
            json2["rows"][k]["seconds_mean"].as_f64().unwrap(),
            json["rows"][k]["seconds_mean"].as_f64().unwrap(),
        );
        assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} vs {b}");
    }
    assert!(json["rows"][1]["seconds_mean"].as_f64().unwrap() > 0.5, "{json}");

    // Bad rows are typed errors.
    let (ok, _, stderr) = run(&[&args[..9], &["--variants", "all:9"]].concat());
    assert!(!ok && stderr.contains("error [100]") && stderr.contains("1..=6"), "{stderr}");
    let (ok, _, stderr) = run(&[&args[..9], &["--variants", "teacher"]].concat());
    assert!(!ok && stderr.contains("distillation mode `teacher`"), "{stderr}");

    // A base configuration file instead of a preset: the rows keep what it sets besides the
    // mode, depth, steps and seed (here the teacher's camera resolution), and the report names it.
    let mut base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("all_2l_seed666/train.config.json")).unwrap())
            .unwrap();
    base["teacher"]["camera"]["frustum"]["image_width"] = serde_json::json!(88);
    base["teacher"]["camera"]["frustum"]["image_height"] = serde_json::json!(32);
    base["seed"] = serde_json::json!(5);
    let config = out.join("base.config.json");
    std::fs::write(&config, base.to_string()).unwrap();
    let out2 = fresh_dir("out-config");
    let with_config = [
        "ablate",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--steps",
        "1",
        "--seeds",
        "1",
        "--variants",
        "all",
    ];
    let (ok, stdout, stderr) = run(&with_config);
    assert!(ok, "ablate --config failed:\n{stdout}\n{stderr}");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out2.join("all_2l_seed5/train.config.json")).unwrap())
            .unwrap();
    assert_eq!(saved["teacher"]["camera"]["frustum"]["image_width"], 88, "{saved}");
    assert_eq!(saved["steps"], 1);
    let md = std::fs::read_to_string(out2.join("ablation.md")).unwrap();
    assert!(md.contains("base.config.json"), "{md}");
    let (ok, _, stderr) = run(&[&with_config[..], &["--preset", "cpu_small"]].concat());
    assert!(!ok && stderr.contains("--preset"), "--config and --preset together: {stderr}");
}
