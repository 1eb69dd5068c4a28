//! The synthetic-world generator end to end: a tiny dataset is generated and
//! - the official nuScenes devkit loads it unchanged (`tests/python/check_devkit.py`),
//! - the same seed writes the same bytes (on any number of threads), another seed different ones,
//! - the tables link up (prev/next per sensor, keyframes, sweeps),
//! - the project's own loader reads it: 3-sweep frames, cameras, boxes, and HDMapNet map
//!   ground truth with dividers and boundaries around the ego,
//! - the LiDAR is randomised per scene (a 10 Hz model writes every second sweep, its mounting
//!   height goes into `calibrated_sensor`), and `off` gives nuScenes' HDL-32E at 20 Hz,
//! - bad options are refused with a clear error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use lidar2map::ErrorCode;
use lidar2map_export::data::nuscenes::NuScenesDataset;
use lidar2map_export::data::rasterize::MapClass;
use lidar2map_export::data::sample::{SampleOptions, TrainingSample};
use lidar2map_export::data::synth::lidar::SensorModel;
use lidar2map_export::data::synth::material::PaintMix;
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
    // check_devkit.py expects nuScenes' own LIDAR_TOP (1.84 m, 20 Hz): randomisation off here,
    // the randomised sensors are loaded by the devkit in the next test.
    let report = generate(&GenerateConfig { sensor_randomisation: false, ..tiny(dir.path(), 3, 1) }).unwrap();
    assert_eq!(report.keyframes, 4);
    assert_eq!(report.images, 4);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_devkit.py");
    let out = Command::new(&py).arg(&script).arg(dir.path()).arg("v1.0-synth").output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "devkit check failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("\"check_devkit\": \"ok\""), "{stdout}");
}

/// The devkit over randomised LiDARs: every scene's keyframe loads (`LidarPointCloud` and a
/// 3-sweep `from_file_multisweep`), its ground lies at minus the calibrated mounting height, the
/// 3-sweep time lag is two sweep periods (0.1 s at 20 Hz, 0.2 s at 10 Hz) and the rings are
/// those of a 32-, 64- or 128-beam sensor.
const DEVKIT_RANDOMISED: &str = r#"
import json, sys
import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
nusc = NuScenes(version=sys.argv[2], dataroot=sys.argv[1], verbose=False)
out = []
for scene in nusc.scene:
    sample = nusc.get("sample", scene["first_sample_token"])
    sample = nusc.get("sample", sample["next"]) if sample["next"] else sample
    tok = sample["data"]["LIDAR_TOP"]
    sd = nusc.get("sample_data", tok)
    h = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])["translation"][2]
    path = nusc.get_sample_data_path(tok)
    pc = LidarPointCloud.from_file(path)
    p = pc.points
    r = np.hypot(p[0], p[1])
    # The ego's own lane ahead and behind (x is lateral in LIDAR_TOP's frame): level with the ego
    # origin on a crowned road too, where the gutters and sidewalks beside it are not.
    ground = float(np.median(p[2][(r > 3.0) & (r < 10.0) & (np.abs(p[0]) < 1.0) & (p[2] < -1.2)]))
    rings = int(np.fromfile(path, dtype=np.float32).reshape(-1, 5)[:, 4].max()) + 1
    multi, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=3)
    lag = float(times.max())
    ok = abs(ground + h) < 0.05 and rings in (32, 64, 128) and multi.points.shape[1] > 2 * p.shape[1]
    hz = 20 if "20 Hz" in scene["description"] else 10
    ok = ok and abs(lag - 2.0 / hz) < 0.011
    out.append({"scene": scene["name"], "height": h, "ground": ground, "rings": rings, "lag": lag, "ok": bool(ok)})
print(json.dumps(out))
sys.exit(0 if all(o["ok"] for o in out) else 1)
"#;

#[test]
fn the_nuscenes_devkit_loads_randomised_lidars() {
    let py = python();
    assert!(
        py.exists(),
        "no Python at {}: run scripts/provision-ort.sh or set LIDAR2MAP_PYTHON",
        py.display()
    );
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenerateConfig { scenes: 4, traffic: 3, pedestrians: 3, ..tiny(dir.path(), 8, 0) };
    let report = generate(&cfg).unwrap();
    let rings: std::collections::BTreeSet<&str> =
        report.scene_sensors.iter().map(|s| s.split_whitespace().nth(1).unwrap()).collect();
    assert!(rings.len() >= 2, "one kind of LiDAR in every scene: {:?}", report.scene_sensors);
    let out =
        Command::new(&py).args(["-c", DEVKIT_RANDOMISED]).arg(dir.path()).arg("v1.0-synth").output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "devkit over randomised LiDARs failed:\n{stdout}\n{}\n{:?}",
        String::from_utf8_lossy(&out.stderr),
        report.scene_sensors
    );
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
    // nuScenes' HDL-32E at 20 Hz (randomisation off): 10 sweeps per keyframe interval.
    generate(&GenerateConfig { sensor_randomisation: false, ..tiny(dir.path(), 5, 2) }).unwrap();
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

/// The LIDAR_TOP calibration's translation and the sorted LiDAR timestamps of a dataset.
fn lidar_timing(root: &Path) -> ([f64; 3], Vec<i64>, usize) {
    let table = |name: &str| -> Vec<serde_json::Value> {
        serde_json::from_slice(&std::fs::read(root.join(format!("v1.0-synth/{name}.json"))).unwrap()).unwrap()
    };
    let calib = table("calibrated_sensor");
    let lidar: Vec<&serde_json::Value> =
        calib.iter().filter(|c| c["camera_intrinsic"].as_array().unwrap().is_empty()).collect();
    assert_eq!(lidar.len(), 1, "one LiDAR calibration per scene");
    let t = lidar[0]["translation"].as_array().unwrap();
    let translation = [0, 1, 2].map(|i| t[i].as_f64().unwrap());
    let sd = table("sample_data");
    let mut ts: Vec<i64> = sd
        .iter()
        .filter(|r| r["calibrated_sensor_token"] == lidar[0]["token"])
        .map(|r| r["timestamp"].as_i64().unwrap())
        .collect();
    ts.sort();
    let keyframes = sd.iter().filter(|r| r["fileformat"] == "pcd" && r["is_key_frame"] == true).count();
    (translation, ts, keyframes)
}

#[test]
fn the_lidar_is_randomised_per_scene_and_off_is_the_nuscenes_hdl32e() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Argoverse 2's pair of VLP-32C turns at 10 Hz: every second sweep slot, 64 rings.
    generate(&GenerateConfig { sensors: vec![SensorModel::Av2], ..tiny(a.path(), 5, 0) }).unwrap();
    let (t, ts, keyframes) = lidar_timing(a.path());
    assert_eq!(keyframes, 4);
    assert_eq!(ts.len(), 20, "2 s at 10 Hz");
    assert!(ts.windows(2).all(|w| w[1] - w[0] == 100_000), "{ts:?}");
    assert!((1.6..=2.1).contains(&t[2]) && t[2] != 1.84, "mounting height {}", t[2]);
    let max_ring = |root: &Path| {
        let dir = root.join("samples/LIDAR_TOP");
        let f = std::fs::read_dir(&dir).unwrap().next().unwrap().unwrap().path();
        let bytes = std::fs::read(&f).unwrap();
        let ring = |c: &[u8]| f32::from_le_bytes([c[16], c[17], c[18], c[19]]);
        bytes.chunks_exact(20).map(ring).fold(0.0f32, f32::max) as usize
    };
    assert_eq!(max_ring(a.path()) + 1, 64);
    // Off: nuScenes' LIDAR_TOP, 1.84 m up, 20 Hz, 32 rings.
    generate(&GenerateConfig { sensor_randomisation: false, ..tiny(b.path(), 5, 0) }).unwrap();
    let (t, ts, _) = lidar_timing(b.path());
    assert_eq!(t, [0.943, 0.0, 1.84]);
    assert_eq!(ts.len(), 40);
    assert!(ts.windows(2).all(|w| w[1] - w[0] == 50_000));
    assert_eq!(max_ring(b.path()) + 1, 32);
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
        (GenerateConfig { sensors: Vec::new(), ..tiny(dir.path(), 0, 1) }, "sensors"),
        (
            GenerateConfig {
                paint_mix: PaintMix { new: 0.0, ..PaintMix::ALL_NEW },
                ..tiny(dir.path(), 0, 1)
            },
            "paint states",
        ),
    ] {
        let err = generate(&cfg).unwrap_err();
        assert_eq!(err.code(), ErrorCode::InvalidArgument);
        assert!(err.to_string().contains(field), "{err}");
    }
}

#[test]
fn a_held_out_town_is_never_in_the_training_split() {
    use lidar2map_export::data::synth::generate::split_is_val;
    // Scene i is in town i % towns; with town 1 of 2 held out, its scenes (odd) are all
    // validation and the even ones split among themselves (every fifth of them).
    let val: Vec<usize> = (0..12).filter(|&i| split_is_val(i, 12, 2, Some(1))).collect();
    assert_eq!(val, vec![1, 3, 5, 7, 8, 9, 11]);
    assert!((0..4).all(|i| split_is_val(i, 4, 2, Some(1)) == (i % 2 == 1)));
    assert_eq!(
        (0..6).map(|i| split_is_val(i, 6, 2, None)).collect::<Vec<_>>(),
        [false, false, false, false, true, false]
    );

    let dir = tempfile::tempdir().unwrap();
    let cfg = GenerateConfig {
        scenes: 4,
        towns: 2,
        held_out_town: true,
        traffic: 2,
        pedestrians: 2,
        ..tiny(dir.path(), 4, 0)
    };
    generate(&cfg).unwrap();
    let read = |f: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.path().join(f)).unwrap()).unwrap()
    };
    let splits = read("splits.json");
    let held_out: Vec<&str> =
        splits["held_out_towns"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(held_out.len(), 1, "{splits}");
    let (logs, scenes) = (read("v1.0-synth/log.json"), read("v1.0-synth/scene.json"));
    let location_of_log: BTreeMap<&str, &str> = logs
        .as_array()
        .unwrap()
        .iter()
        .map(|l| (l["token"].as_str().unwrap(), l["location"].as_str().unwrap()))
        .collect();
    let town_of_scene: BTreeMap<&str, &str> = scenes
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["name"].as_str().unwrap(), location_of_log[s["log_token"].as_str().unwrap()]))
        .collect();
    let names = |part: &str| -> Vec<String> {
        splits[part].as_array().unwrap().iter().map(|v| v.as_str().unwrap().to_string()).collect()
    };
    let (train, val) = (names("train"), names("val"));
    assert!(!train.is_empty() && !val.is_empty(), "{splits}");
    for s in &train {
        assert_ne!(town_of_scene[s.as_str()], held_out[0], "training scene {s} is in the held-out town");
    }
    let in_held_out: Vec<&str> =
        town_of_scene.iter().filter(|(_, t)| **t == held_out[0]).map(|(s, _)| *s).collect();
    assert_eq!(in_held_out.len(), 2, "{town_of_scene:?}");
    assert!(in_held_out.iter().all(|s| val.iter().any(|v| v == s)), "{in_held_out:?} vs {val:?}");

    // One town cannot be held out.
    let e = generate(&GenerateConfig { towns: 1, held_out_town: true, ..tiny(dir.path(), 4, 0) })
        .unwrap_err()
        .to_string();
    assert!(e.contains("held-out town") && e.contains("1 towns"), "{e}");
}

/// The ground returns of each keyframe in its ego frame (`|x| < 8 m`, `|y| < 12 m`, below 0.25 m)
/// and the ego pose's height.
fn ground_near_ego(root: &Path) -> Vec<(f64, Vec<[f64; 3]>)> {
    let ds = NuScenesDataset::open(root, "v1.0-synth").unwrap();
    let opts = SampleOptions { map_grid: None, ..SampleOptions::default() };
    ds.all_frames()
        .unwrap()
        .iter()
        .map(|f| {
            let s = TrainingSample::load(f, None, &opts).unwrap();
            let w = &s.sweeps[0];
            let pts = w
                .points_in_sensor
                .points
                .iter()
                .map(|p| w.ego_from_sensor.transform_point([p.x_m as f64, p.y_m as f64, p.z_m as f64]))
                .filter(|q| q[0].abs() < 8.0 && q[1].abs() < 12.0 && q[2] < 0.25)
                .collect();
            (w.world_from_ego.translation_m()[2], pts)
        })
        .collect()
}

#[test]
fn crowned_roads_lift_the_ego_and_fall_to_the_gutters_and_off_is_flat() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = |p: &Path| GenerateConfig { sensor_randomisation: false, ..tiny(p, 3, 0) };
    generate(&cfg(a.path())).unwrap();
    generate(&GenerateConfig { road_crowns: false, ..cfg(b.path()) }).unwrap();
    let pct = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q) as usize]
    };
    let mut lifted = 0;
    for (crowned, root) in [(true, a.path()), (false, b.path())] {
        for (ego_z, pts) in ground_near_ego(root) {
            // The ego's origin is on the road: the returns under its own lane are at z = 0.
            let mut lane: Vec<f64> =
                pts.iter().filter(|q| q[0].abs() < 5.0 && q[1].abs() < 0.8).map(|q| q[2]).collect();
            let lane_z = pct(&mut lane, 0.5);
            assert!(lane_z.abs() < 0.02, "crowned {crowned}: the ego lane's ground at {lane_z} m");
            let mut all: Vec<f64> = pts.iter().map(|q| q[2]).collect();
            let low = pct(&mut all, 0.01);
            if crowned {
                // 1-3 % over a half width of 3.5-10 m (flat in intersections): the ego stands
                // up to 30 cm above the gutters, which (with the lawn beside them) lie that far
                // below its frame.
                assert!((0.0..0.31).contains(&ego_z), "ego {ego_z} m above the gutters");
                if ego_z > 0.02 {
                    lifted += 1;
                    assert!(low < -0.03 - 0.5 * ego_z, "lowest ground {low} m, ego at {ego_z} m");
                }
            } else {
                assert_eq!(ego_z, 0.0);
                assert!(low > -0.045, "flat: nothing below the lawn (-0.03 m), found {low} m");
            }
        }
    }
    assert!(lifted > 0, "no keyframe on a crowned stretch");
}
