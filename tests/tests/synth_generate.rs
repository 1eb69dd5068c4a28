//! The synthetic-world generator end to end: a tiny dataset is generated and
//! - the official nuScenes devkit loads it unchanged (`tests/python/check_devkit.py`),
//! - the same seed writes the same bytes (on any number of threads), another seed different ones,
//! - the tables link up (prev/next per sensor, keyframes, sweeps),
//! - the project's own loader reads it: 3-sweep frames, cameras, boxes, and HDMapNet map
//!   ground truth with dividers and boundaries around the ego,
//! - bad options are refused with a clear error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use lidar2map::ErrorCode;
use lidar2map_export::data::nuscenes::NuScenesDataset;
use lidar2map_export::data::rasterize::MapClass;
use lidar2map_export::data::sample::{SampleOptions, TrainingSample};
use lidar2map_export::data::synth::{generate, GenerateConfig};

fn tiny(out: &Path, seed: u64, cameras: usize) -> GenerateConfig {
    GenerateConfig {
        out_dir: out.to_path_buf(),
        scenes: 1,
        seed,
        cameras,
        scene_duration_s: 2.0,
        image_size: (176, 64),
        towns: 1,
        town_grid: (3, 3),
        traffic: 6,
        pedestrians: 6,
        progress: false,
        ..GenerateConfig::default()
    }
}

/// The Python of the project's virtual environment (`scripts/provision-ort.sh` makes it), or
/// `LIDAR2MAP_PYTHON`.
fn python() -> PathBuf {
    if let Ok(p) = std::env::var("LIDAR2MAP_PYTHON") {
        return PathBuf::from(p);
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python")
}

#[test]
fn the_nuscenes_devkit_loads_a_generated_dataset() {
    let py = python();
    assert!(
        py.exists(),
        "no Python at {}: run scripts/provision-ort.sh (it installs nuscenes-devkit into .venv) or set LIDAR2MAP_PYTHON",
        py.display()
    );
    let probe = Command::new(&py)
        .args(["-c", "import nuscenes.nuscenes, nuscenes.map_expansion.map_api"])
        .output()
        .unwrap();
    assert!(
        probe.status.success(),
        "{} cannot import the nuScenes devkit (pip install nuscenes-devkit, see scripts/provision-ort.sh): {}",
        py.display(),
        String::from_utf8_lossy(&probe.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let report = generate(&tiny(dir.path(), 3, 1)).unwrap();
    assert_eq!(report.keyframes, 4);
    assert_eq!(report.images, 4);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_devkit.py");
    let out = Command::new(&py).arg(&script).arg(dir.path()).arg("v1.0-synth").output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "devkit check failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("\"check_devkit\": \"ok\""), "{stdout}");
}

fn files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn the_same_seed_writes_the_same_bytes() {
    let (a, b, c) =
        (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    generate(&tiny(a.path(), 11, 2)).unwrap();
    // The second run on a single thread: ray casting order must not matter.
    let one_thread = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    one_thread.install(|| generate(&tiny(b.path(), 11, 2))).unwrap();
    generate(&tiny(c.path(), 12, 2)).unwrap();
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert!(fa.len() > 40, "only {} files", fa.len());
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(fb[k] == *v, "{} differs between two runs with the same seed", k.display());
    }
    let sd = Path::new("v1.0-synth/sample_data.json");
    assert_ne!(fa[sd], fc[sd], "another seed gave the same sample_data");
}

#[test]
fn tables_link_up_per_sensor() {
    let dir = tempfile::tempdir().unwrap();
    generate(&tiny(dir.path(), 5, 2)).unwrap();
    let table = |name: &str| -> Vec<serde_json::Value> {
        serde_json::from_slice(&std::fs::read(dir.path().join(format!("v1.0-synth/{name}.json"))).unwrap())
            .unwrap()
    };
    let (sd, samples, sensors, calib) =
        (table("sample_data"), table("sample"), table("sensor"), table("calibrated_sensor"));
    let by_token: BTreeMap<&str, &serde_json::Value> =
        sd.iter().map(|r| (r["token"].as_str().unwrap(), r)).collect();
    let channel_of_calib: BTreeMap<&str, &str> = calib
        .iter()
        .map(|c| {
            let s = sensors.iter().find(|s| s["token"] == c["sensor_token"]).unwrap();
            (c["token"].as_str().unwrap(), s["channel"].as_str().unwrap())
        })
        .collect();
    let mut per_channel: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for r in &sd {
        let ch = channel_of_calib[r["calibrated_sensor_token"].as_str().unwrap()];
        let e = per_channel.entry(ch).or_default();
        e.0 += 1;
        e.1 += r["is_key_frame"].as_bool().unwrap() as usize;
        // Links are mutual and stay within the channel, timestamps increase along them.
        let next = r["next"].as_str().unwrap();
        if !next.is_empty() {
            let n = by_token[next];
            assert_eq!(n["prev"], r["token"]);
            assert_eq!(channel_of_calib[n["calibrated_sensor_token"].as_str().unwrap()], ch);
            assert!(n["timestamp"].as_i64().unwrap() > r["timestamp"].as_i64().unwrap());
        }
        let file = dir.path().join(r["filename"].as_str().unwrap());
        let len = std::fs::metadata(&file).unwrap().len();
        if ch == "LIDAR_TOP" {
            assert!(len > 0 && len.is_multiple_of(20), "{}: {len} bytes is not N x 5 f32", file.display());
        }
    }
    // 2 s at 2 Hz: 4 keyframes; 20 Hz sweeps with 9 before the first keyframe.
    assert_eq!(samples.len(), 4);
    assert_eq!(per_channel["LIDAR_TOP"], (9 + 3 * 10 + 1, 4));
    assert_eq!(per_channel["CAM_FRONT"], (4, 4));
    assert_eq!(per_channel["CAM_BACK"], (4, 4));
    let splits: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("splits.json")).unwrap()).unwrap();
    assert_eq!(splits["train"], serde_json::json!(["scene-0001"]));
}

#[test]
fn the_loader_reads_frames_and_map_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    generate(&tiny(dir.path(), 21, 2)).unwrap();
    let ds = NuScenesDataset::open(dir.path(), "v1.0-synth").unwrap();
    let frames = ds.all_frames().unwrap();
    assert_eq!(frames.len(), 4);
    let map = ds.map_geometry(&frames[0].location).unwrap();
    let (mut dividers, mut boundaries) = (0, 0);
    for f in &frames {
        assert_eq!(f.cameras.len(), 2);
        assert!(!f.boxes.is_empty(), "frame {} has no boxes", f.token);
        let s = TrainingSample::load(f, Some(&map), &SampleOptions::default()).unwrap();
        assert_eq!(s.sweeps.len(), 3, "the keyframe and two earlier sweeps");
        assert!(s.sweeps.iter().all(|w| w.points_in_sensor.len() > 10_000));
        let labels = s.map.unwrap();
        dividers += labels.count(MapClass::Divider);
        boundaries += labels.count(MapClass::Boundary);
    }
    assert!(dividers > 1000 && boundaries > 1000, "dividers {dividers}, boundaries {boundaries} cells");
}

#[test]
fn bad_options_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    for (cfg, field) in [
        (GenerateConfig { cameras: 7, ..tiny(dir.path(), 0, 1) }, "cameras"),
        (GenerateConfig { scenes: 0, ..tiny(dir.path(), 0, 1) }, "scenes"),
        (GenerateConfig { version: "../x".into(), ..tiny(dir.path(), 0, 1) }, "version"),
        (GenerateConfig { image_size: (8, 4), ..tiny(dir.path(), 0, 1) }, "image size"),
    ] {
        let err = generate(&cfg).unwrap_err();
        assert_eq!(err.code(), ErrorCode::InvalidArgument);
        assert!(err.to_string().contains(field), "{err}");
    }
}
