//! `lidar2map demo` at a tiny size, as a user runs it: every stage's outputs, the metrics
//! recomputed from the label PNGs by an independent Python script, and the stage cache
//! (a second run reuses everything; deleting one stage's output reruns it and the stages
//! after it only).

use std::path::Path;
use std::process::Command;

fn demo(out: &Path) -> String {
    let result = Command::new(env!("CARGO_BIN_EXE_lidar2map"))
        .args(["demo", "--out"])
        .arg(out)
        .args(["--scenes", "2", "--duration", "2.5", "--steps", "3", "--threads", "1"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&result.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "demo failed:\n{stdout}\n{stderr}");
    stdout
}

/// The status column of the final table, per stage.
fn statuses(stdout: &str) -> Vec<(String, String)> {
    let table = stdout.split("stage      status").nth(1).unwrap_or_else(|| panic!("no table:\n{stdout}"));
    table
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            let (stage, status) = (w.next()?, w.next()?);
            ["ran", "cached"].contains(&status).then(|| (stage.to_string(), status.to_string()))
        })
        .collect()
}

fn expect(stdout: &str, expected: &[(&str, &str)]) {
    let got = statuses(stdout);
    let want: Vec<(String, String)> = expected.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect();
    assert_eq!(got, want, "{stdout}");
}

fn repo_root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn demo_writes_everything_recomputable_and_caches_its_stages() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let first = demo(&out);
    expect(&first, &[("data", "ran"), ("train", "ran"), ("export", "ran"), ("evaluate", "ran")]);
    // The last town is held out: its scenes are the validation, and no training scene visits it.
    let splits: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("data/splits.json")).unwrap()).unwrap();
    assert_eq!(splits["held_out_towns"].as_array().map(Vec::len), Some(1), "{splits}");
    assert_eq!(splits["val"], serde_json::json!(["scene-0002"]), "{splits}");
    assert!(first.contains("1 training and 1 validation scenes (held-out town "), "{first}");
    for f in [
        "metrics.json",
        "global_map.png",
        "global_vs_truth.png",
        "model/student.fp32.onnx",
        "model/student.fp16.onnx",
        "train/loss.png",
        "map/manifest.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing:\n{first}");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let frames = metrics["label_pngs"]["frames"].as_array().unwrap();
    assert!(!frames.is_empty());
    for f in frames {
        for key in ["pred", "truth", "picture"] {
            assert!(out.join(f[key].as_str().unwrap()).is_file(), "{key} of {f}");
        }
    }
    assert_eq!(metrics["validation_keyframes"].as_u64().unwrap() as usize, frames.len());
    for key in ["student_fp32", "student_fp16"] {
        let m = metrics[key]["miou"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&m), "{key} {m}");
    }
    assert!(metrics["fps"]["fp16_engine"].as_f64().unwrap() > 0.0);

    // The FP16 mIoU from the PNGs, by Python, equals metrics.json's.
    let python = repo_root().join(".venv/bin/python");
    let script = repo_root().join("tests/python/recompute_miou.py");
    let py = Command::new(&python).arg(&script).arg(&out).output().unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let recomputed: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(recomputed["frames"].as_u64().unwrap() as usize, frames.len());
    let (a, b) = (recomputed["miou"].as_f64().unwrap(), metrics["student_fp16"]["miou"].as_f64().unwrap());
    assert!((a - b).abs() < 1e-12, "Python {a} vs metrics.json {b}");
    let per_class = metrics["student_fp16"]["iou"].as_array().unwrap();
    for (p, m) in recomputed["iou"].as_array().unwrap().iter().zip(per_class) {
        match (p.as_f64(), m.as_f64()) {
            (Some(p), Some(m)) => assert!((p - m).abs() < 1e-12, "{p} vs {m}"),
            (p, m) => assert_eq!(p, m),
        }
    }

    // A second run reuses every stage.
    let second = demo(&out);
    expect(&second, &[("data", "cached"), ("train", "cached"), ("export", "cached"), ("evaluate", "cached")]);

    // Deleting the FP16 model reruns the export and the evaluation only.
    std::fs::remove_file(out.join("model/student.fp16.onnx")).unwrap();
    let third = demo(&out);
    expect(&third, &[("data", "cached"), ("train", "cached"), ("export", "ran"), ("evaluate", "ran")]);

    // Deleting metrics.json reruns the evaluation only.
    std::fs::remove_file(out.join("metrics.json")).unwrap();
    let fourth = demo(&out);
    expect(&fourth, &[("data", "cached"), ("train", "cached"), ("export", "cached"), ("evaluate", "ran")]);
}
