//! The generator's driver: builds the towns, drives each scene, casts the sensors and writes the
//! dataset in the nuScenes layout.
//!
//! Output: `<out>/<version>/*.json` (tables), `<out>/samples/<CHANNEL>/` (keyframe files),
//! `<out>/sweeps/LIDAR_TOP/` (the sweeps between keyframes, 20 or 10 Hz as the scene's LiDAR
//! turns), `<out>/maps/expansion/
//! <location>.json` (HD maps), `<out>/maps/<token>.png` (basic map rasters) and
//! `<out>/splits.json` (train / val scene names: every fifth scene is validation, and every
//! scene of a held-out town; `held_out_towns` names it).

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};

use super::actors::{park_vehicles, ActorShape, ParkedVehicle};
use super::annotations::{annotate, vocab, SceneObject, Source, Vocab};
use super::camera::{encode_jpeg, nuscenes_cameras, render, CameraSpec, Lighting};
use super::config::{GenerateConfig, GenerateReport, LOCATIONS};
use super::crown::RoadSurface;
use super::ego::{self, Timeline};
use super::layout::Layout;
use super::lidar::{simulate_sweep, to_pcd_bin, LidarSpec, Sweep};
use super::map_expansion::build_map;
use super::map_png::semantic_prior;
use super::mesh::{MeshBuilder, TaggedMesh};
use super::preview::{write_preview, BoxInEgo, PreviewInputs};
use super::raycast::SceneView;
use super::rng::{hash2, Stream, SynthRng};
use super::road_graph::{Dir, Town, TownParams};
use super::route::{build_route, lane_point, LaneRef};
use super::scenery::Scenery;
use super::traffic::{simulate, ActorState, Driver, Walker};
use super::writer::{
    pose_fields, write_json, CalibratedSensorRec, EgoPoseRec, LogRec, MapRec, SampleDataRec, SampleRec,
    SceneRec, Tables,
};
use crate::data::map_expansion::MapExpansion;
use crate::data::rasterize::{rasterize_ego_patch, RasterOptions};
use lidar2map::points::Point;
use lidar2map::pose::Pose;
use lidar2map::GridSpec;
use lidar2map::{Error, Result};

/// Objects farther than this from the ego are left out of the per-sweep actor mesh, metres.
const ACTOR_MESH_RADIUS_M: f64 = 95.0;
/// 2026-05-01 00:00:00 UTC in microseconds: the first scene's start.
const BASE_TIME_US: i64 = 1_777_593_600_000_000;

/// A built town.
struct TownData {
    town: Town,
    /// Its carriageways' heights (crowns).
    surface: RoadSurface,
    statics: TaggedMesh,
    parked: Vec<ParkedVehicle>,
    /// The road height under each parked vehicle, metres.
    parked_z_m: Vec<f64>,
    map_index: usize,
}

fn mkdir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
}

fn write_file(p: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(p, bytes).map_err(|e| Error::io(p, e))
}

fn build_town(cfg: &GenerateConfig, t: usize, tables: &mut Tables, rng: &mut SynthRng) -> Result<TownData> {
    let (location, drive) = LOCATIONS[t];
    let mut trng = SynthRng::new(cfg.seed, Stream::Town(t as u64));
    let params = TownParams { grid: cfg.town_grid, ..TownParams::default() };
    let town = Town::generate(&mut trng, location, drive, params);
    let layout = Layout::of(&town);
    let scenery = Scenery::generate(&town, &mut trng);
    let parked = park_vehicles(&town, &mut trng);
    let mut prng = SynthRng::new(cfg.seed, Stream::Paint(t as u64));
    let markings = super::world::draw_markings(&layout, &cfg.paint_mix, &mut prng);
    let surface = if cfg.road_crowns {
        RoadSurface::crowned(&layout, &mut SynthRng::new(cfg.seed, Stream::Crown(t as u64)))?
    } else {
        RoadSurface::flat(&layout)?
    };
    let statics = super::world::build_static_world_with(&layout, &markings, &surface, &scenery)?;
    let mut mrng = SynthRng::new(cfg.seed, Stream::MapTokens(t as u64));
    let map = build_map(&town, &layout, &mut mrng);
    let maps = cfg.out_dir.join("maps");
    write_json(&maps.join("expansion").join(format!("{location}.json")), &map)?;
    let token = rng.token();
    let filename = format!("maps/{token}.png");
    semantic_prior(&layout, town.canvas_m).write_png(&cfg.out_dir.join(&filename))?;
    tables.map.push(MapRec { token, log_tokens: Vec::new(), category: "semantic_prior".into(), filename });
    let parked_z_m = parked.iter().map(|p| surface.height_m(p.pos)).collect();
    Ok(TownData { town, surface, statics, parked, parked_z_m, map_index: tables.map.len() - 1 })
}

/// Generates the dataset described by `cfg`.
pub fn generate(cfg: &GenerateConfig) -> Result<GenerateReport> {
    cfg.validate()?;
    let started = Instant::now();
    let root = &cfg.out_dir;
    let cams = nuscenes_cameras(cfg.cameras, cfg.image_size.0, cfg.image_size.1);
    for d in [
        root.join(&cfg.version),
        root.join("maps/expansion"),
        root.join("samples/LIDAR_TOP"),
        root.join("sweeps/LIDAR_TOP"),
    ] {
        mkdir(&d)?;
    }
    for c in &cams {
        mkdir(&root.join("samples").join(c.channel))?;
    }
    let mut tables = Tables::default();
    let mut drng = SynthRng::new(cfg.seed, Stream::DatasetTokens);
    let vocab = vocab(&mut tables, &mut drng, &cams);
    let n_towns = cfg.towns.min(cfg.scenes);
    let towns: Vec<TownData> =
        (0..n_towns).map(|t| build_town(cfg, t, &mut tables, &mut drng)).collect::<Result<_>>()?;
    let timeline = Timeline::for_duration(cfg.scene_duration_s);
    let bar = if cfg.progress {
        ProgressBar::new((cfg.scenes * timeline.sweeps()) as u64)
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) =
        ProgressStyle::with_template("{msg} [{bar:32}] {pos}/{len} sweeps, {per_sec}, eta {eta}")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    let mut report = GenerateReport::default();
    let mut names = Vec::new();
    for i in 0..cfg.scenes {
        let td = &towns[i % n_towns];
        let name = format!("scene-{:04}", i + 1);
        bar.set_message(format!("{name} ({})", td.town.location));
        scene(cfg, i, &name, td, &cams, &vocab, &timeline, &mut tables, &mut report, &bar)?;
        names.push(name);
    }
    bar.finish_and_clear();
    for log in &tables.log {
        if let Some(td) = towns.iter().find(|t| t.town.location == log.location) {
            tables.map[td.map_index].log_tokens.push(log.token.clone());
        }
    }
    tables.write(&root.join(&cfg.version))?;
    let held_out = cfg.held_out_town.then(|| n_towns - 1);
    let val_of = |i: usize| split_is_val(i, names.len(), n_towns, held_out);
    let val: Vec<&String> = names.iter().enumerate().filter(|(i, _)| val_of(*i)).map(|(_, n)| n).collect();
    let train: Vec<&String> = names.iter().enumerate().filter(|(i, _)| !val_of(*i)).map(|(_, n)| n).collect();
    let held_out_towns: Vec<&str> = held_out.map(|t| towns[t].town.location.as_str()).into_iter().collect();
    write_json(
        &root.join("splits.json"),
        &serde_json::json!({ "train": train, "val": val, "held_out_towns": held_out_towns }),
    )?;
    report.scenes = cfg.scenes;
    report.total_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Every fifth scene is validation (with at least one when there are two or more scenes).
pub fn is_val(index: usize, scenes: usize) -> bool {
    if scenes < 2 {
        return false;
    }
    index % 5 == 4 || (scenes < 5 && index == scenes - 1)
}

/// The side of scene `index` of `scenes` spread over `towns` in turn (scene `i` in town
/// `i % towns`): every scene of the `held_out` town is validation; the other towns' scenes,
/// numbered among themselves, split as [`is_val`].
pub fn split_is_val(index: usize, scenes: usize, towns: usize, held_out: Option<usize>) -> bool {
    let towns = towns.max(1);
    match held_out {
        Some(t) if towns >= 2 => {
            if index % towns == t {
                return true;
            }
            let others: Vec<usize> = (0..scenes).filter(|i| i % towns != t).collect();
            let k = others.iter().position(|&i| i == index).unwrap_or(0);
            // The held-out town is validation already: the others keep every fifth scene for
            // an in-town validation, without forcing one when they are fewer than five.
            others.len() >= 5 && is_val(k, others.len())
        }
        _ => is_val(index, scenes),
    }
}

#[allow(clippy::too_many_arguments)]
fn scene(
    cfg: &GenerateConfig,
    index: usize,
    name: &str,
    td: &TownData,
    cams: &[CameraSpec],
    vocab: &Vocab,
    timeline: &Timeline,
    tables: &mut Tables,
    report: &mut GenerateReport,
    bar: &ProgressBar,
) -> Result<()> {
    let town = &td.town;
    let mut rng = SynthRng::new(cfg.seed, Stream::Scene(index as u64));
    let mut tok = SynthRng::new(cfg.seed, Stream::SceneTokens(index as u64));
    let duration = timeline.sweeps() as f64 / ego::SWEEP_HZ;
    // The ego's route, then the traffic around it.
    let long: Vec<usize> = (0..town.edges.len()).filter(|&e| town.edges[e].length_m() > 60.0).collect();
    let e0 = long.get(rng.int(0, long.len().saturating_sub(1))).copied().unwrap_or(0);
    let d0 = if rng.chance(0.5) { Dir::Forward } else { Dir::Backward };
    let lane0 = rng.int(0, town.edges[e0].drivable_lanes(d0) - 1);
    let u0 = rng.uniform(5.0, (town.edges[e0].length_m() - 40.0).max(6.0));
    let ego_speed = rng.uniform(7.0, 12.0);
    let ego_path = build_route(
        town,
        &mut rng,
        LaneRef { edge: e0, dir: d0, lane: lane0 },
        u0,
        ego_speed * duration + 80.0,
        ego_speed,
    );
    let mut near: BTreeSet<usize> = ego_path.edges.iter().copied().collect();
    for &e in &ego_path.edges {
        let ed = &town.edges[e];
        for n in [ed.from.0, ed.to.0] {
            near.extend(town.intersections[n].arms.iter().flatten().map(|a| a.edge));
        }
    }
    let near: Vec<usize> = near.into_iter().collect();
    let route_edges: Vec<usize> = ego_path.edges.clone();
    let mut drivers =
        vec![Driver { path: ego_path, s_m: 0.0, v_mps: ego_speed * 0.8, shape: ego::ego_shape() }];
    let mut tries = 0;
    while drivers.len() < 1 + cfg.traffic && tries < 40 * cfg.traffic.max(1) {
        tries += 1;
        let e = near[rng.int(0, near.len() - 1)];
        let dir = if rng.chance(0.5) { Dir::Forward } else { Dir::Backward };
        let edge = &town.edges[e];
        let lane = rng.int(0, edge.drivable_lanes(dir) - 1);
        if edge.length_m() < 20.0 {
            continue;
        }
        let u = rng.uniform(3.0, edge.length_m() - 8.0);
        let p = lane_point(town, e, dir, edge.lane_offset_m(dir, lane, town.drive), u);
        if drivers.iter().any(|d| d.path.point_at(d.s_m).dist(p) < 14.0) {
            continue;
        }
        let shape = ActorShape::random_vehicle(&mut rng);
        let speed = rng.uniform(7.0, 13.0);
        let path =
            build_route(town, &mut rng, LaneRef { edge: e, dir, lane }, u, speed * duration + 80.0, speed);
        drivers.push(Driver { path, s_m: 0.0, v_mps: speed * 0.7, shape });
    }
    let walkers: Vec<Walker> = (0..cfg.pedestrians)
        .map(|_| {
            let e = if rng.chance(0.7) {
                route_edges[rng.int(0, route_edges.len() - 1)]
            } else {
                near[rng.int(0, near.len() - 1)]
            };
            Walker::random(town, e, &mut rng)
        })
        .collect();
    let sun_el = rng.uniform(25.0, 65.0).to_radians();
    let sun_az = rng.uniform(0.0, std::f64::consts::TAU);
    let light = Lighting {
        sun: [
            (sun_el.cos() * sun_az.cos()) as f32,
            (sun_el.cos() * sun_az.sin()) as f32,
            sun_el.sin() as f32,
        ],
        ambient: rng.uniform(0.35, 0.5) as f32,
    };
    let states = simulate(&mut drivers, timeline.sweeps(), 1.0 / ego::SWEEP_HZ);
    let mut objects: Vec<SceneObject> = Vec::new();
    for (i, p) in td.parked.iter().enumerate() {
        objects.push(SceneObject {
            source: Source::Parked(i),
            shape: p.shape,
            instance: None,
            last_annotation: None,
        });
    }
    for (i, d) in drivers.iter().enumerate().skip(1) {
        objects.push(SceneObject {
            source: Source::Driver(i),
            shape: d.shape,
            instance: None,
            last_annotation: None,
        });
    }
    for (i, w) in walkers.iter().enumerate() {
        objects.push(SceneObject {
            source: Source::Walker(i),
            shape: w.shape,
            instance: None,
            last_annotation: None,
        });
    }
    let pose_of = |o: &SceneObject, k: usize| -> (ActorState, f64) {
        match o.source {
            Source::Parked(i) => {
                let p = &td.parked[i];
                (ActorState { pos: p.pos, yaw_rad: p.yaw_rad, speed_mps: 0.0 }, td.parked_z_m[i])
            }
            Source::Driver(i) => (states[k][i], td.surface.height_m(states[k][i].pos)),
            Source::Walker(i) => walkers[i].state(town, k as f64 / ego::SWEEP_HZ),
        }
    };
    // Log, calibration, scene.
    let start_us = BASE_TIME_US + index as i64 * 600_000_000;
    let secs = (start_us / 1_000_000) % 86_400;
    let logfile = format!("n900-2026-05-01-{:02}-{:02}-{:02}+0000", secs / 3600, secs / 60 % 60, secs % 60);
    let log_token = tok.token();
    tables.log.push(LogRec {
        token: log_token.clone(),
        logfile: logfile.clone(),
        vehicle: "n900".into(),
        date_captured: "2026-05-01".into(),
        location: town.location.clone(),
    });
    // The scene's LiDAR, from its own stream (so the other draws do not depend on it).
    let spec = if cfg.sensor_randomisation {
        LidarSpec::randomised(&cfg.sensors, &mut SynthRng::new(cfg.seed, Stream::Sensor(index as u64)))
    } else {
        LidarSpec::nuscenes_top()
    };
    report.scene_sensors.push(spec.describe());
    let slots = spec.slots_per_sweep();
    let lidar_mount = spec.ego_from_lidar();
    let (t, r) = pose_fields(&lidar_mount);
    let lidar_calib = tok.token();
    tables.calibrated_sensor.push(CalibratedSensorRec {
        token: lidar_calib.clone(),
        sensor_token: vocab.lidar_sensor.clone(),
        translation: t,
        rotation: r,
        camera_intrinsic: Vec::new(),
    });
    let cam_calib: Vec<String> = cams
        .iter()
        .zip(&vocab.camera_sensors)
        .map(|(c, sensor)| {
            let (t, r) = pose_fields(&c.ego_from_camera);
            let token = tok.token();
            tables.calibrated_sensor.push(CalibratedSensorRec {
                token: token.clone(),
                sensor_token: sensor.clone(),
                translation: t,
                rotation: r,
                camera_intrinsic: c.intrinsic().to_vec(),
            });
            token
        })
        .collect();
    let scene_token = tok.token();
    let sample_tokens: Vec<String> = (0..timeline.keyframes).map(|_| tok.token()).collect();
    let mut last_lidar: Option<usize> = None;
    let mut last_cam: Vec<Option<usize>> = vec![None; cams.len()];
    let preview_keyframe = 4.min(timeline.keyframes - 1);
    for k in 0..timeline.sweeps() {
        // A 10 Hz LiDAR fills every second slot; keyframes (every tenth) always have a sweep.
        if (k as i64 - ego::PRE_ROLL_SWEEPS as i64).rem_euclid(slots as i64) != 0 {
            bar.inc(1);
            continue;
        }
        let ts = start_us + (timeline.time_s(k) * 1e6).round() as i64;
        let ego_state = states[k][0];
        let world_from_ego = ego::world_from_ego_on(&ego_state, &td.surface);
        let world_from_lidar = world_from_ego.then(&lidar_mount);
        let mut mb = MeshBuilder::new();
        let mut obj_states = Vec::with_capacity(objects.len());
        for (oi, o) in objects.iter().enumerate() {
            let (st, z) = pose_of(o, k);
            if st.pos.dist(ego_state.pos) < ACTOR_MESH_RADIUS_M {
                o.shape.mesh(&mut mb, st.pos, z, st.yaw_rad, oi as u32);
            }
            obj_states.push((st, z));
        }
        let movers = mb.build()?;
        let view = SceneView {
            statics: &td.statics,
            ground: Some(super::world::ground_plane()),
            movers: movers.as_ref(),
        };
        let lidar_key = hash2(cfg.seed, ((index as u64) << 24) | k as u64);
        let t_lidar = Instant::now();
        let sweep = simulate_sweep(&spec, &view, &world_from_lidar, lidar_key);
        report.lidar_s += t_lidar.elapsed().as_secs_f64();
        report.lidar_rays += sweep.rays as u64;
        report.lidar_points += sweep.points.len() as u64;
        let keyframe = timeline.keyframe_of(k);
        let folder = if keyframe.is_some() { "samples" } else { "sweeps" };
        let filename = format!("{folder}/LIDAR_TOP/{logfile}__LIDAR_TOP__{ts}.pcd.bin");
        write_file(&cfg.out_dir.join(&filename), &to_pcd_bin(&sweep.points))?;
        let sample_token = sample_tokens[timeline.sample_of(k)].clone();
        let sd = push_sample_data(
            tables,
            &mut tok,
            &mut last_lidar,
            SampleDataRec {
                token: String::new(),
                sample_token: sample_token.clone(),
                ego_pose_token: String::new(),
                calibrated_sensor_token: lidar_calib.clone(),
                timestamp: ts,
                fileformat: "pcd".into(),
                is_key_frame: keyframe.is_some(),
                height: 0,
                width: 0,
                filename,
                prev: String::new(),
                next: String::new(),
            },
            &world_from_ego,
        );
        let _ = sd;
        report.sweeps += 1;
        if let Some(j) = keyframe {
            tables.sample.push(SampleRec {
                token: sample_token.clone(),
                timestamp: ts,
                prev: if j > 0 { sample_tokens[j - 1].clone() } else { String::new() },
                next: sample_tokens.get(j + 1).cloned().unwrap_or_default(),
                scene_token: scene_token.clone(),
            });
            report.keyframes += 1;
            let mut first_image: Option<Vec<u8>> = None;
            for (ci, cam) in cams.iter().enumerate() {
                let world_from_cam = world_from_ego.then(&cam.ego_from_camera);
                let t_cam = Instant::now();
                let key =
                    hash2(cfg.seed ^ 0xCA3E_0000, ((index as u64) << 32) | ((k as u64) << 3) | ci as u64);
                let rgb = render(cam, &view, &world_from_cam, &light, key);
                report.camera_s += t_cam.elapsed().as_secs_f64();
                report.camera_rays += cam.pixels() as u64;
                let jpg = encode_jpeg(&rgb, cam.width, cam.height, cfg.jpeg_quality)?;
                let filename = format!("samples/{ch}/{logfile}__{ch}__{ts}.jpg", ch = cam.channel);
                write_file(&cfg.out_dir.join(&filename), &jpg)?;
                push_sample_data(
                    tables,
                    &mut tok,
                    &mut last_cam[ci],
                    SampleDataRec {
                        token: String::new(),
                        sample_token: sample_token.clone(),
                        ego_pose_token: String::new(),
                        calibrated_sensor_token: cam_calib[ci].clone(),
                        timestamp: ts,
                        fileformat: "jpg".into(),
                        is_key_frame: true,
                        height: cam.height,
                        width: cam.width,
                        filename,
                        prev: String::new(),
                        next: String::new(),
                    },
                    &world_from_ego,
                );
                report.images += 1;
                if ci == 0 {
                    first_image = Some(rgb);
                }
            }
            let boxes = annotate(
                &mut objects,
                &obj_states,
                &sweep,
                &view,
                &world_from_lidar,
                &ego_state,
                &sample_token,
                vocab,
                tables,
                &mut tok,
            );
            report.annotations += boxes.len();
            if index == 0 && j == preview_keyframe {
                if let Some(path) = &cfg.preview {
                    preview(
                        path,
                        &cfg.out_dir,
                        name,
                        &format!(
                            "{} {} HZ {:.2} M",
                            spec.model.name(),
                            spec.rotation_hz,
                            spec.mount_height_m
                        ),
                        town,
                        &sweep,
                        &lidar_mount,
                        &world_from_ego,
                        &boxes,
                        cams.first(),
                        first_image.as_deref(),
                    )?;
                }
            }
        }
        bar.inc(1);
    }
    tables.scene.push(SceneRec {
        token: scene_token,
        log_token,
        nbr_samples: timeline.keyframes,
        first_sample_token: sample_tokens[0].clone(),
        last_sample_token: sample_tokens[timeline.keyframes - 1].clone(),
        name: name.to_string(),
        description: format!(
            "synthetic {} town ({} traffic), seed {}, {} moving vehicles, {} pedestrians, LiDAR {}",
            town.location,
            if town.drive == super::road_graph::DriveSide::Right { "right-hand" } else { "left-hand" },
            cfg.seed,
            drivers.len() - 1,
            walkers.len(),
            spec.describe()
        ),
    });
    Ok(())
}

/// Appends a sample_data record (with its ego pose, sharing its token) linked after `last`.
fn push_sample_data(
    tables: &mut Tables,
    tok: &mut SynthRng,
    last: &mut Option<usize>,
    mut rec: SampleDataRec,
    world_from_ego: &Pose,
) -> usize {
    rec.token = tok.token();
    rec.ego_pose_token = rec.token.clone();
    let (translation, rotation) = pose_fields(world_from_ego);
    tables.ego_pose.push(EgoPoseRec {
        token: rec.token.clone(),
        timestamp: rec.timestamp,
        rotation,
        translation,
    });
    if let Some(i) = *last {
        rec.prev = tables.sample_data[i].token.clone();
        tables.sample_data[i].next = rec.token.clone();
    }
    tables.sample_data.push(rec);
    *last = Some(tables.sample_data.len() - 1);
    tables.sample_data.len() - 1
}

#[allow(clippy::too_many_arguments)]
fn preview(
    path: &Path,
    out_dir: &Path,
    name: &str,
    sensor: &str,
    town: &Town,
    sweep: &Sweep,
    ego_from_lidar: &Pose,
    world_from_ego: &Pose,
    boxes: &[BoxInEgo],
    cam: Option<&CameraSpec>,
    image: Option<&[u8]>,
) -> Result<()> {
    let pts: Vec<Point> = sweep
        .points
        .iter()
        .map(|p| {
            let q = ego_from_lidar.transform_point([p[0] as f64, p[1] as f64, p[2] as f64]);
            Point { x_m: q[0] as f32, y_m: q[1] as f32, z_m: q[2] as f32, intensity: p[3], time_lag_s: 0.0 }
        })
        .collect();
    // The map ground truth through the loader's reader and rasteriser, from the file just written.
    let map = MapExpansion::read(&MapExpansion::path_for(out_dir, &town.location))?.to_map_geometry();
    let grid = GridSpec::MAP_SETTING;
    let labels = rasterize_ego_patch(&map, &world_from_ego.to_bev(), &grid, &RasterOptions::default())?;
    let t = world_from_ego.translation_m();
    let title = format!(
        "{name} KEYFRAME 5, {}, EGO AT ({:.0}, {:.0}), {} POINTS, {}",
        town.location,
        t[0],
        t[1],
        pts.len(),
        sensor.to_uppercase()
    );
    let blank = vec![0u8; 704 * 256 * 3];
    let camera = match (cam, image) {
        (Some(c), Some(img)) => (c.channel, img, c.width as usize, c.height as usize),
        _ => ("NO CAMERA", blank.as_slice(), 704, 256),
    };
    write_preview(
        path,
        &PreviewInputs { title: &title, points_in_ego: &pts, boxes, camera, map: Some((&labels, &grid)) },
    )
}
