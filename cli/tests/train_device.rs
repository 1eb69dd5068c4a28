//! `lidar2map train --device`, `--devices`, `--bench-steps` and `--teacher-from` as a user runs
//! them, on the real Argoverse 2 log in `../shared/data` (LiDAR-only: `--cameras 0`).

mod common;

use common::{lidar2map, shared_dir, text};

fn train(extra: &[&str]) -> std::process::Output {
    let dir = tempfile::tempdir().unwrap();
    let av2 = shared_dir().join("data/av2-7fab2350");
    let run = dir.path().join("run");
    let base = ["train", "--data", av2.to_str().unwrap(), "--out", run.to_str().unwrap()];
    let preset = ["--preset", "cpu_demo", "--cameras", "0"];
    lidar2map(&[&base[..], &preset[..], extra].concat(), &[])
}

fn fails(extra: &[&str]) -> String {
    let out = train(extra);
    let (stdout, stderr) = text(&out);
    assert!(!out.status.success(), "{extra:?} succeeded:\n{stdout}");
    assert!(stderr.starts_with("lidar2map: error [100]"), "{stderr}");
    stderr
}

#[test]
fn bad_devices_are_typed_errors_that_say_what_to_do() {
    let e = fails(&["--device", "tpu"]);
    assert!(e.contains("unknown backend `tpu`") && e.contains("cuda:N"), "{e}");
    let e = fails(&["--device", "cuda:x"]);
    assert!(e.contains("index `x` is not a number"), "{e}");
    let e = fails(&["--device", "flex:2"]);
    assert!(e.contains("takes no index"), "{e}");
    // The README's build has no CUDA or ROCm backend: the error names the cargo feature.
    for (device, feature) in [("cuda:0", "cuda"), ("rocm", "rocm")] {
        let e = fails(&["--device", device]);
        assert!(e.contains("built without") && e.contains(&format!("--features {feature}")), "{e}");
    }
}

#[test]
fn bench_steps_prints_where_the_time_goes() {
    let out = train(&["--bench-steps", "2"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("2 timed steps of batch 2 on flex"), "{stdout}");
    for phase in ["data", "forward", "backward", "optimiser", "total"] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(phase))
            .unwrap_or_else(|| panic!("no {phase} line: {stdout}"));
        let seconds: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        // The data loader assembles the batches ahead: the step's data time is the upload and
        // may round to 0 on a small world.
        assert!(if phase == "data" { seconds >= 0.0 } else { seconds > 0.0 }, "{line}");
    }
    let assembly: f64 = stdout
        .lines()
        .find_map(|l| {
            l.strip_prefix("(the data loader's batch assembly, on its worker thread beside the steps: ")
        })
        .and_then(|l| l.strip_suffix(" s/step)"))
        .unwrap_or_else(|| panic!("no assembly line: {stdout}"))
        .parse()
        .unwrap();
    assert!(assembly >= 0.0, "{stdout}");
    let rate: f64 = stdout
        .lines()
        .find_map(|l| l.strip_suffix(" samples/s"))
        .unwrap_or_else(|| panic!("no samples/s: {stdout}"))
        .parse()
        .unwrap();
    assert!(rate > 0.0, "{stdout}");
    let e = fails(&["--bench-steps", "0"]);
    assert!(e.contains("at least 1 step"), "{e}");
}

#[test]
fn devices_train_data_parallel_and_refuse_mixed_backends() {
    let e = fails(&["--devices", "cuda:0,wgpu:0"]);
    assert!(e.contains("mixed backends (cuda and wgpu)") && e.contains("cuda:0,cuda:1"), "{e}");
    let e = fails(&["--devices", "flex,flex,flex"]);
    assert!(e.contains("batch of 2 frames cannot be split over 3 devices") && e.contains("--batch"), "{e}");
    let e = fails(&["--devices", "cuda:0,cuda:1"]);
    assert!(e.contains("built without") && e.contains("--features cuda"), "{e}");
    // Two replicas on the one CPU device: the step benchmark runs a data-parallel step.
    let out = train(&["--devices", "flex,flex", "--batch", "4", "--bench-steps", "1"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    assert!(stdout.contains("1 timed steps of batch 4 on flex,flex"), "{stdout}");
}

#[test]
fn teacher_from_names_what_it_cannot_use() {
    let e = fails(&["--teacher-from", "/nonexistent/teacher-run"]);
    assert!(e.contains("/nonexistent/teacher-run"), "{e}");
    let not_a_run = shared_dir().join("data/av2-7fab2350");
    let not_a_run = not_a_run.to_str().unwrap();
    let e = fails(&["--distillation", "baseline", "--teacher-from", not_a_run]);
    assert!(e.contains("feature_kd, logit_kd or all with a frozen teacher"), "{e}");
    let e = fails(&["--distillation", "all", "--teacher-from", not_a_run]);
    assert!(e.contains("av2-7fab2350") && e.contains("no checkpoint"), "{e}");
}

#[test]
fn sweeps_and_mixed_sweeps_reach_the_saved_configuration() {
    let e = fails(&["--sweeps", "0"]);
    assert!(e.contains("sweeps.sweeps") && e.contains(">= 1"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let av2 = shared_dir().join("data/av2-7fab2350");
    let run = dir.path().join("run");
    let args = ["train", "--data", av2.to_str().unwrap(), "--out", run.to_str().unwrap()];
    let flags = ["--preset", "cpu_demo", "--cameras", "0", "--steps", "1", "--val-every", "1"];
    let out = lidar2map(&[&args[..], &flags[..], &["--sweeps", "2", "--mixed-sweeps"]].concat(), &[]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("train.config.json")).unwrap()).unwrap();
    assert_eq!(saved["sweeps"]["sweeps"], 2, "{saved}");
    assert_eq!(saved["mixed_sweep_counts"], true, "{saved}");
}
