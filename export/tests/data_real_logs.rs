//! Real data from ../shared/data: the nuScenes sample (LiDAR sweep, calibration, ego pose,
//! the onenorth drivable area) and the Argoverse 2 log (sweeps, poses, vector map). Each test
//! writes a PNG (labels + LiDAR points from above) under `$CARGO_TARGET_TMPDIR/lidar2map-data`
//! (or `$LIDAR2MAP_TEST_OUT`).

use std::path::{Path, PathBuf};

use lidar2map::points::Point;
use lidar2map::pose::Pose;
use lidar2map::GridSpec;
use lidar2map_export::data::av2::Av2Log;
use lidar2map_export::data::av2_ground::EgoHeightSource;
use lidar2map_export::data::geojson::read_polygons;
use lidar2map_export::data::geometry::union_polygons;
use lidar2map_export::data::preview::{render_bev, BevLayers};
use lidar2map_export::data::rasterize::{
    rasterize_ego_patch, MapClass, MapGeometry, MapLabels, RasterOptions,
};
use lidar2map_export::data::sample::{
    BoxRecord, LidarSweep, SampleOptions, SweepFormat, SweepRecord, TrainingSample,
};
use lidar2map_export::data::vehicle_gt::rasterize_vehicles;
use serde_json::Value;

fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn out_dir() -> PathBuf {
    let dir = std::env::var_os("LIDAR2MAP_TEST_OUT")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_TARGET_TMPDIR")).join("lidar2map-data"));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn matrix(v: &Value) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = v[r][c].as_f64().unwrap();
        }
    }
    m
}

/// Points of a sweep moved into its own ego frame.
fn points_in_ego(sweep: &LidarSweep) -> Vec<Point> {
    sweep
        .points_in_sensor
        .points
        .iter()
        .map(|p| {
            let q =
                sweep.ego_from_sensor.transform_point([f64::from(p.x_m), f64::from(p.y_m), f64::from(p.z_m)]);
            Point { x_m: q[0] as f32, y_m: q[1] as f32, z_m: q[2] as f32, ..*p }
        })
        .collect()
}

/// Distance (m) from the ego origin to the nearest `class` cell in the strip |x| < 2 m, on the
/// left (+y) and on the right (-y).
fn lateral_distances(gt: &MapLabels, grid: &GridSpec, class: MapClass) -> (Option<f32>, Option<f32>) {
    let (mut left, mut right) = (None::<f32>, None::<f32>);
    for r in 0..gt.rows {
        for c in 0..gt.cols {
            if gt.label_at(r, c) != Some(class as u8) {
                continue;
            }
            let (x, y) = grid.cell_centre_m(r, c);
            if x.abs() < 2.0 {
                let slot = if y > 0.0 { &mut left } else { &mut right };
                *slot = Some(slot.map_or(y.abs(), |d: f32| d.min(y.abs())));
            }
        }
    }
    (left, right)
}

#[test]
fn nuscenes_sample_sweep_loads_and_boundary_around_ego_is_plausible() {
    let dir = shared_dir().join("data/nuscenes-sample");
    // The info file is Python's JSON: unknown velocities are written as bare NaN.
    let text = std::fs::read_to_string(dir.join("info.json")).unwrap().replace("NaN", "null");
    let info: Value = serde_json::from_str(&text).unwrap();
    let d = &info["data_list"][0];
    let world_from_ego = Pose::from_matrix_row_major(&matrix(&d["ego2global"])).unwrap();
    let ego_from_lidar = Pose::from_matrix_row_major(&matrix(&d["lidar_points"]["lidar2ego"])).unwrap();
    let record = SweepRecord {
        path: dir.join(d["lidar_points"]["lidar_path"].as_str().unwrap()),
        format: SweepFormat::NuScenesBin,
        ego_from_sensor: ego_from_lidar,
        world_from_ego,
        timestamp_s: d["timestamp"].as_f64().unwrap(),
        is_key_frame: true,
    };
    let sweep = record.load().unwrap();
    assert_eq!(sweep.points_in_sensor.len(), 34_688);
    assert!(sweep.points_in_sensor.ring.iter().all(|&r| r < 32));
    // The LiDAR sits about 1.84 m above the ego origin, about 0.94 m forward.
    let t = ego_from_lidar.translation_m();
    assert!((t[2] - 1.84).abs() < 0.01 && (t[0] - 0.94).abs() < 0.01, "{t:?}");
    let pts = points_in_ego(&sweep);
    let grid = GridSpec::MAP_SETTING;
    let in_grid = pts.iter().filter(|p| grid.cell_of(p.x_m, p.y_m, p.z_m).is_some()).count();
    assert!(in_grid > 15_000, "{in_grid} points in the 60 m x 30 m grid");
    // Ground returns near the ego lie about 1.8 m below the sensor, at ego z ≈ 0.
    let mut near_z: Vec<f32> =
        pts.iter().filter(|p| p.x_m.hypot(p.y_m) < 8.0 && p.x_m.hypot(p.y_m) > 3.0).map(|p| p.z_m).collect();
    near_z.sort_by(f32::total_cmp);
    let median = near_z[near_z.len() / 2];
    assert!(median.abs() < 0.4, "median ego z of near returns {median}");

    // The ego lies inside the drivable area (polygon #1 of the onenorth layer).
    let areas = read_polygons(&shared_dir().join("data/maps/nuscenes_onenorth_drivable_area.json")).unwrap();
    let ego = world_from_ego.translation_m();
    assert!((ego[0] - 411.30).abs() < 0.01 && (ego[1] - 1180.89).abs() < 0.01);
    assert!(areas[1].contains([ego[0], ego[1]]), "ego {ego:?} should be inside drivable-area polygon #1");
    assert!(union_polygons(&areas[1..2]).iter().any(|p| p.contains([ego[0], ego[1]])));

    // The drivable-area contour rasterised with the boundary code.
    let map = MapGeometry { boundary_areas: areas, ..Default::default() };
    let bev = world_from_ego.to_bev();
    let gt = rasterize_ego_patch(&map, &bev, &grid, &RasterOptions::default()).unwrap();
    let boundary = gt.count(MapClass::Boundary);
    let (r0, c0) = grid.cell_of(0.0, 0.0, 0.0).unwrap();
    assert_eq!(gt.label_at(r0, c0), Some(0), "no boundary under the ego");
    // Road edges on both sides of the ego, at plausible road half-widths.
    let (left, right) = lateral_distances(&gt, &grid, MapClass::Boundary);
    println!("boundary cells {boundary}, nearest boundary left {left:?} m, right {right:?} m");
    assert!((2_000..40_000).contains(&boundary), "{boundary} boundary cells");
    for (side, dist) in [("left", left), ("right", right)] {
        let dist = dist.unwrap_or_else(|| panic!("no boundary on the {side} of the ego"));
        assert!((1.5..15.0).contains(&dist), "{side} boundary at {dist} m");
    }

    // Vehicle boxes (mmdetection3d LiDAR frame: x, y, z, dx, dy, dz, yaw; car .. motorcycle = 0..6).
    let names = ["car", "truck", "trailer", "bus", "construction", "bicycle", "motorcycle"];
    let world_from_lidar = world_from_ego.then(&ego_from_lidar);
    let boxes: Vec<BoxRecord> = d["instances"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|inst| {
            let label = inst["bbox_label_3d"].as_i64()?;
            let b: Vec<f64> = inst["bbox_3d"].as_array()?.iter().filter_map(Value::as_f64).collect();
            let name = names.get(usize::try_from(label).ok()?)?;
            let lidar_from_box = Pose::from_xy_yaw(b[0], b[1], b[6]);
            Some(BoxRecord {
                category: format!("vehicle.{name}"),
                instance: String::new(),
                world_from_box: world_from_lidar.then(&lidar_from_box),
                length_m: b[3],
                width_m: b[4],
                height_m: b[5],
            })
        })
        .collect();
    let vehicles = rasterize_vehicles(&boxes, &world_from_ego, &grid).unwrap();
    assert!(vehicles.contains(&1));

    let pic = render_bev(
        &BevLayers {
            grid: &grid,
            map: Some(&gt),
            vehicles: Some(&vehicles),
            points_in_ego: &pts,
            title: "nuScenes scene-0061: drivable-area boundary",
        },
        2,
    );
    let path = out_dir().join("nuscenes_sample_boundary.png");
    pic.write_png(&path).unwrap();
    println!("wrote {}", path.display());
}

#[test]
fn av2_log_poses_map_and_ground_truth_for_both_sweeps() {
    let log = Av2Log::open(&shared_dir().join("data/av2-7fab2350")).unwrap();
    assert_eq!(log.poses.len(), 2_706);
    assert_eq!(log.lidar_sweeps.len(), 2);
    assert_eq!(log.city, "PIT");
    assert_eq!(log.log_id, "7fab2350-7eaf-3b7e-a39d-6937a4c1bede");
    assert!(log.cameras.len() >= 7, "{} cameras", log.cameras.len());
    let frames = log.frames().unwrap();
    assert_eq!(frames.len(), 2);
    let p0 = frames[0].world_from_ego.translation_m();
    let p1 = frames[1].world_from_ego.translation_m();
    // AV2's pose is at (5223.81, 2385.37, 69.07); the road-level ego sits 0.32 m below it
    // along the ego's own z, which the road's grade tilts by a few degrees (2 cm in x here).
    assert!((p0[0] - 5223.81).abs() < 0.03 && (p0[1] - 2385.37).abs() < 0.03, "{p0:?}");
    assert!((p0[2] - (69.07 - 0.32)).abs() < 0.02, "{p0:?}");
    let moved = ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2)).sqrt();
    assert!((0.03..0.12).contains(&moved), "ego moved {moved} m between sweeps");
    // The second frame carries both sweeps, newest first.
    assert_eq!(frames[1].sweeps.len(), 2);
    assert!(frames[1].sweeps[0].timestamp_s > frames[1].sweeps[1].timestamp_s);
    assert!(!frames[0].boxes.is_empty(), "cuboids of the first sweep");

    let map = log.map_geometry().unwrap();
    assert!(!map.dividers.is_empty() && map.ped_crossing_lines.len() == 22 && map.boundary_areas.len() == 13);
    let union = union_polygons(&map.boundary_areas);
    assert!(union.iter().any(|p| p.contains([p0[0], p0[1]])), "ego inside the drivable area");

    // AV2's ego origin is the rear axle, above the road; the frames' ego is on the road, as
    // nuScenes' (whose sample's ground returns lie at z ~ 0, see the test above).
    let h = log.ego_origin_height_m;
    assert_eq!(log.ego_origin_height_source, EgoHeightSource::GroundRaster { poses: 2_706 });
    assert!((0.30..0.35).contains(&h), "ego origin {h} m above the road");
    // World geometry is unchanged: a point of the file lands where AV2's own pose puts it.
    let sweep = &frames[0].sweeps[0];
    let t_key: i64 = frames[0].token.parse().unwrap();
    let (_, av2_pose) = log.poses.iter().min_by_key(|(t, _)| (**t - t_key).abs()).unwrap();
    let p_file = [4.0, -2.0, -0.3];
    let ours = sweep.world_from_ego.transform_point(sweep.ego_from_sensor.transform_point(p_file));
    let theirs = av2_pose.transform_point(p_file);
    assert!((0..3).all(|i| (ours[i] - theirs[i]).abs() < 1e-9), "{ours:?} vs {theirs:?}");
    assert!((sweep.ego_from_sensor.translation_m()[2] - h).abs() < 1e-12);
    for cam in &frames[0].cameras {
        let c = frames[0].world_from_ego.then(&cam.ego_from_camera).translation_m();
        let raw_cam = av2_pose.then(&log.extrinsics[&cam.channel]).translation_m();
        assert!((0..3).all(|i| (c[i] - raw_cam[i]).abs() < 1e-6), "{}: {c:?} vs {raw_cam:?}", cam.channel);
    }

    let grid = GridSpec::MAP_SETTING;
    let opts = SampleOptions { vehicle_grid: Some(grid), ..Default::default() };
    for (k, frame) in frames.iter().enumerate() {
        let s = TrainingSample::load(frame, Some(&map), &opts).unwrap();
        assert_eq!(s.sweeps[0].points_in_sensor.len(), [99_229, 99_466][k]);
        // The road near the ego (3..10 m ahead and behind, within 2 m of the centreline) at
        // z ~ 0 in the ego frame, as in nuScenes: its median within 10 cm of zero (AV2's own
        // frame puts it at -0.33 m; the road's grade tilts it by about ±0.1 m over that span).
        let mut road: Vec<f32> = points_in_ego(&s.sweeps[0])
            .iter()
            .filter(|p| (3.0..10.0).contains(&p.x_m.abs()) && p.y_m.abs() < 2.0)
            .map(|p| p.z_m)
            .collect();
        road.sort_by(f32::total_cmp);
        let median = road[road.len() / 2];
        assert!(road.len() > 1_000 && median.abs() < 0.1, "{} road points, median z {median}", road.len());
        let gt = s.map.as_ref().unwrap();
        let (div, ped, bnd) =
            (gt.count(MapClass::Divider), gt.count(MapClass::PedCrossing), gt.count(MapClass::Boundary));
        println!("AV2 sweep {k}: divider {div}, ped_crossing {ped}, boundary {bnd} cells");
        assert!(div > 500 && bnd > 500, "dividers {div}, boundaries {bnd}");
        let (r0, c0) = grid.cell_of(0.0, 0.0, 0.0).unwrap();
        assert_ne!(gt.label_at(r0, c0), Some(MapClass::Boundary as u8));
        let pts = points_in_ego(&s.sweeps[0]);
        let pic = render_bev(
            &BevLayers {
                grid: &grid,
                map: Some(gt),
                vehicles: s.vehicles.as_deref(),
                points_in_ego: &pts,
                title: &format!("AV2 7fab2350 sweep {k}"),
            },
            2,
        );
        let path = out_dir().join(format!("av2_sweep{k}_gt.png"));
        pic.write_png(&path).unwrap();
        println!("wrote {}", path.display());
    }
}
