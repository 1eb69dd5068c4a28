//! Domain randomisation of the synthetic world, measured on a generated dataset (real
//! generation, files read back as a user would):
//! - scenes have different LiDARs (32 / 64 / 128 rings), rotation rates (sweep timestamps 50 or
//!   100 ms apart) and mounting heights, and the height written to `calibrated_sensor` is the
//!   one the points were simulated at (ground at z = -height in the sensor frame);
//! - paint reflectivity varies per marking: the median intensity of the paint returns differs
//!   widely between markings, follows their drawn state, and some markings are barely brighter
//!   than asphalt;
//! - the spread of asphalt intensity grows with range.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use lidar2map::pose::Pose;
use lidar2map_export::data::synth::geom2::{point_in_polygon, V2};
use lidar2map_export::data::synth::layout::Layout;
use lidar2map_export::data::synth::material::{MarkingCondition, PaintState};
use lidar2map_export::data::synth::rng::{Stream, SynthRng};
use lidar2map_export::data::synth::road_graph::{Town, TownParams};
use lidar2map_export::data::synth::world::draw_markings;
use lidar2map_export::data::synth::{generate, GenerateConfig, LOCATIONS};
use serde_json::Value;

const SEED: u64 = 7;

fn config(out: &Path) -> GenerateConfig {
    GenerateConfig {
        out_dir: out.to_path_buf(),
        scenes: 6,
        seed: SEED,
        cameras: 0,
        scene_duration_s: 2.0,
        towns: 1,
        town_grid: (3, 3),
        traffic: 4,
        pedestrians: 4,
        progress: false,
        ..GenerateConfig::default()
    }
}

/// One LiDAR file: its scene, timestamp, `world_from_lidar`, the height in its calibration and
/// its points (sensor frame: x, y, z, intensity, ring).
struct LidarFile {
    scene: String,
    timestamp: i64,
    world_from_lidar: Pose,
    height_m: f64,
    points: Vec<[f32; 5]>,
}

struct Dataset {
    files: Vec<LidarFile>,
    /// Scene name → description.
    descriptions: BTreeMap<String, String>,
    cfg: GenerateConfig,
}

fn table(root: &Path, name: &str) -> Vec<Value> {
    serde_json::from_slice(&std::fs::read(root.join(format!("v1.0-synth/{name}.json"))).unwrap()).unwrap()
}

fn by_token(rows: &[Value]) -> HashMap<String, &Value> {
    rows.iter().map(|r| (r["token"].as_str().unwrap().to_string(), r)).collect()
}

fn f64s<const N: usize>(v: &Value) -> [f64; N] {
    let a = v.as_array().unwrap();
    std::array::from_fn(|i| a[i].as_f64().unwrap())
}

fn read_points(path: &Path) -> Vec<[f32; 5]> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(bytes.len() % 20, 0, "{}", path.display());
    bytes
        .chunks_exact(20)
        .map(|c| {
            std::array::from_fn(|i| f32::from_le_bytes([c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]]))
        })
        .collect()
}

fn dataset() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| {
        let root = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("synth_randomisation");
        let _ = std::fs::remove_dir_all(&root);
        let cfg = config(&root);
        generate(&cfg).unwrap();
        let (scenes, samples, sd, poses, calib) = (
            table(&root, "scene"),
            table(&root, "sample"),
            table(&root, "sample_data"),
            table(&root, "ego_pose"),
            table(&root, "calibrated_sensor"),
        );
        let (scene_by, sample_by, pose_by, calib_by) =
            (by_token(&scenes), by_token(&samples), by_token(&poses), by_token(&calib));
        let files = sd
            .iter()
            .filter(|r| r["fileformat"] == "pcd")
            .map(|r| {
                let sample = sample_by[r["sample_token"].as_str().unwrap()];
                let scene = scene_by[sample["scene_token"].as_str().unwrap()];
                let pose = pose_by[r["ego_pose_token"].as_str().unwrap()];
                let cs = calib_by[r["calibrated_sensor_token"].as_str().unwrap()];
                let world_from_ego =
                    Pose::from_translation_quaternion(f64s(&pose["translation"]), f64s(&pose["rotation"]))
                        .unwrap();
                let t = f64s::<3>(&cs["translation"]);
                let ego_from_lidar = Pose::from_translation_quaternion(t, f64s(&cs["rotation"])).unwrap();
                LidarFile {
                    scene: scene["name"].as_str().unwrap().to_string(),
                    timestamp: r["timestamp"].as_i64().unwrap(),
                    world_from_lidar: world_from_ego.then(&ego_from_lidar),
                    height_m: t[2],
                    points: read_points(&root.join(r["filename"].as_str().unwrap())),
                }
            })
            .collect();
        let descriptions = scenes
            .iter()
            .map(|s| {
                (s["name"].as_str().unwrap().to_string(), s["description"].as_str().unwrap().to_string())
            })
            .collect();
        Dataset { files, descriptions, cfg }
    })
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

fn std(v: &[f32]) -> f32 {
    let m = v.iter().sum::<f32>() / v.len() as f32;
    (v.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / v.len() as f32).sqrt()
}

#[test]
fn scenes_have_different_lidars_and_their_calibration_matches_the_points() {
    let d = dataset();
    let mut per_scene: BTreeMap<&str, Vec<&LidarFile>> = BTreeMap::new();
    for f in &d.files {
        per_scene.entry(&f.scene).or_default().push(f);
    }
    assert_eq!(per_scene.len(), d.cfg.scenes);
    let (mut rings_seen, mut heights, mut periods) = (BTreeSet::new(), BTreeSet::new(), BTreeSet::new());
    for (scene, files) in &per_scene {
        let desc = &d.descriptions[*scene];
        let rings = files.iter().flat_map(|f| f.points.iter().map(|p| p[4] as usize)).max().unwrap() + 1;
        assert!([32, 64, 128].contains(&rings), "{scene}: {rings} rings ({desc})");
        assert!(desc.contains(&format!("{rings} beams")), "{scene}: {rings} rings but {desc}");
        rings_seen.insert(rings);
        // The sweep rate: timestamps 50 ms (20 Hz) or 100 ms (10 Hz) apart, as described.
        let mut ts: Vec<i64> = files.iter().map(|f| f.timestamp).collect();
        ts.sort();
        let gaps: BTreeSet<i64> = ts.windows(2).map(|w| w[1] - w[0]).collect();
        let period = if desc.contains(" 10 Hz") { 100_000 } else { 50_000 };
        assert_eq!(gaps, BTreeSet::from([period]), "{scene}: sweep gaps {gaps:?} ({desc})");
        // 2 s: 40 sweep slots of 50 ms; a 10 Hz sensor fills every second one.
        assert_eq!(
            files.len(),
            if period == 50_000 { 40 } else { 20 },
            "{scene}: {} sweeps ({desc})",
            files.len()
        );
        periods.insert(period);
        // One mounting height per scene, and the ground is that far below the sensor.
        let h = files[0].height_m;
        assert!(files.iter().all(|f| f.height_m == h));
        assert!((1.6..=2.1).contains(&h), "{scene}: height {h}");
        heights.insert((h * 1000.0).round() as i64);
        let mut ground_z: Vec<f32> = files
            .iter()
            .flat_map(|f| f.points.iter())
            .filter(|p| (3.0..10.0).contains(&p[0].hypot(p[1])) && p[2] < -1.2)
            .map(|p| p[2])
            .collect();
        assert!(ground_z.len() > 5000, "{scene}: {} near ground points", ground_z.len());
        let z = median(&mut ground_z);
        assert!((z as f64 + h).abs() < 0.04, "{scene}: ground at sensor z {z}, calibrated height {h}");
        for f in files {
            assert!(f.points.len() <= 60_000, "{scene}: {} points in one sweep ({desc})", f.points.len());
        }
    }
    assert!(rings_seen.len() >= 2, "every scene has {rings_seen:?} rings");
    assert!(heights.len() >= 3, "mounting heights {heights:?}");
    assert_eq!(periods.len(), 2, "sweep periods {periods:?}");
}

/// The paint of the generated town as 1 m quads (the mesh's segments), with their marking, in a
/// 2 m grid.
struct PaintIndex {
    quads: Vec<([V2; 4], usize)>,
    grid: HashMap<(i64, i64), Vec<usize>>,
    markings: Vec<MarkingCondition>,
}

impl PaintIndex {
    fn of(cfg: &GenerateConfig) -> Self {
        // The town and its paint exactly as the generator builds them (town 0, its streams).
        let (location, drive) = LOCATIONS[0];
        let mut trng = SynthRng::new(cfg.seed, Stream::Town(0));
        let town = Town::generate(
            &mut trng,
            location,
            drive,
            TownParams { grid: cfg.town_grid, ..TownParams::default() },
        );
        let layout = Layout::of(&town);
        let markings = draw_markings(&layout, &cfg.paint_mix, &mut SynthRng::new(cfg.seed, Stream::Paint(0)));
        let mut quads = Vec::new();
        let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for p in &layout.paint {
            for i in 1..p.left.len().min(p.right.len()) {
                let q = [p.left[i - 1], p.left[i], p.right[i], p.right[i - 1]];
                let (x0, x1) = q.iter().fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v.x), b.max(v.x)));
                let (y0, y1) = q.iter().fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v.y), b.max(v.y)));
                for cx in (x0 / 2.0).floor() as i64..=(x1 / 2.0).floor() as i64 {
                    for cy in (y0 / 2.0).floor() as i64..=(y1 / 2.0).floor() as i64 {
                        grid.entry((cx, cy)).or_default().push(quads.len());
                    }
                }
                quads.push((q, p.marking));
            }
        }
        PaintIndex { quads, grid, markings }
    }

    fn marking_at(&self, p: V2) -> Option<usize> {
        let cell = ((p.x / 2.0).floor() as i64, (p.y / 2.0).floor() as i64);
        self.grid
            .get(&cell)?
            .iter()
            .find(|&&i| point_in_polygon(p, &self.quads[i].0))
            .map(|&i| self.quads[i].1)
    }
}

/// Road-surface returns: (marking or None for asphalt, intensity, horizontal range).
fn road_returns(d: &Dataset, index: &PaintIndex) -> Vec<(Option<usize>, f32, f32)> {
    let mut out = Vec::new();
    for f in &d.files {
        for p in &f.points {
            let w = f.world_from_lidar.transform_point([p[0] as f64, p[1] as f64, p[2] as f64]);
            // Carriageway and paint at 0..5 mm; lawn is at -30 mm, sidewalks at 100 mm and up.
            if !(-0.012..0.017).contains(&w[2]) {
                continue;
            }
            out.push((index.marking_at(V2::new(w[0], w[1])), p[3], p[0].hypot(p[1])));
        }
    }
    out
}

#[test]
fn paint_intensity_varies_per_marking_and_some_markings_are_lidar_faint() {
    let d = dataset();
    let index = PaintIndex::of(&d.cfg);
    let mut per_marking: BTreeMap<usize, Vec<f32>> = BTreeMap::new();
    let mut asphalt = Vec::new();
    for (m, v, r) in road_returns(d, &index) {
        match m {
            Some(m) => per_marking.entry(m).or_default().push(v),
            None if r < 20.0 => asphalt.push(v),
            None => {}
        }
    }
    let asphalt_median = median(&mut asphalt);
    let medians: Vec<(PaintState, f32)> = per_marking
        .iter_mut()
        .filter(|(_, v)| v.len() >= 25)
        .map(|(m, v)| (index.markings[*m].state, median(v)))
        .collect();
    assert!(medians.len() >= 12, "only {} markings with enough returns", medians.len());
    let values: Vec<f32> = medians.iter().map(|m| m.1).collect();
    let faint = values.iter().filter(|&&v| v <= asphalt_median + 6.0).count();
    let bright = values.iter().filter(|&&v| v >= 40.0).count();
    let spread = std(&values);
    eprintln!(
        "asphalt median {asphalt_median}; {} markings: std of medians {spread:.1}, {faint} LiDAR-faint, {bright} bright",
        values.len()
    );
    assert!(spread > 18.0, "std of the per-marking median intensity {spread}: {medians:?}");
    assert!(faint >= 2, "no marking is LiDAR-faint (asphalt median {asphalt_median}): {medians:?}");
    assert!(bright >= 2, "no bright marking: {medians:?}");
    // The spread comes from the drawn states: new markings are brighter than worn, worn than faded.
    let mean_of = |s: PaintState| {
        let v: Vec<f32> = medians.iter().filter(|m| m.0 == s).map(|m| m.1).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
    };
    let (new, worn, faded) =
        (mean_of(PaintState::New), mean_of(PaintState::Worn), mean_of(PaintState::Faded));
    let (new, faded) = (new.expect("no new marking seen"), faded.expect("no faded marking seen"));
    assert!(new > 2.0 * faded, "new {new} vs faded {faded}");
    if let Some(worn) = worn {
        assert!(new > worn && worn > faded, "new {new}, worn {worn}, faded {faded}");
    }
}

#[test]
fn asphalt_intensity_spreads_more_at_range() {
    let d = dataset();
    let index = PaintIndex::of(&d.cfg);
    let (mut near, mut far) = (Vec::new(), Vec::new());
    for (m, v, r) in road_returns(d, &index) {
        if m.is_some() {
            continue;
        }
        if (8.0..12.0).contains(&r) {
            near.push(v);
        } else if (30.0..45.0).contains(&r) {
            far.push(v);
        }
    }
    assert!(near.len() > 2000 && far.len() > 500, "{} near, {} far asphalt returns", near.len(), far.len());
    let (sn, sf) = (std(&near), std(&far));
    eprintln!(
        "asphalt intensity std: {sn:.2} at 8-12 m ({} returns), {sf:.2} at 30-45 m ({})",
        near.len(),
        far.len()
    );
    assert!(sf > 1.2 * sn, "asphalt intensity std {sf} at 30-45 m, {sn} at 8-12 m");
}
