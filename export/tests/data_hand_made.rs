//! Hand-made nuScenes-layout data: a map with known elements gives known cells; a small
//! dataset loads into frames with the right sweeps, cameras and boxes; bad input gives
//! errors naming the file and the token.

use std::path::Path;

use lidar2map::pose::BevPose;
use lidar2map::GridSpec;
use lidar2map_export::data::geometry::Rect;
use lidar2map_export::data::map_expansion::MapExpansion;
use lidar2map_export::data::nuscenes::NuScenesDataset;
use lidar2map_export::data::rasterize::{rasterize_ego_patch, rasterize_world_rect, MapClass, RasterOptions};
use lidar2map_export::data::sample::{SampleOptions, TrainingSample};
use serde_json::{json, Value};

/// Ego at world (500, 300), heading along world +x: ego x = world x - 500, ego y = world y - 300.
const EGO: BevPose = BevPose { x_m: 500.0, y_m: 300.0, yaw_rad: 0.0 };

/// A map in the map-expansion schema:
/// - divider A along ego y = 3.075 (row 120) across the whole patch;
/// - divider B along ego y = 5.475 (row 136), close to the road edge;
/// - a 4 m x 6 m pedestrian crossing at ego x 10..14, y -10..-4;
/// - the road: two overlapping polygons (a road_segment and a lane) covering ego
///   x -50..50, y -11.925..6.075, whose union has edges at rows 20 and 140.
fn hand_made_map() -> Value {
    let mut nodes = Vec::new();
    let mut node = |name: &str, x: f64, y: f64| {
        nodes.push(json!({"token": name, "x": x + 500.0, "y": y + 300.0}));
        name.to_string()
    };
    let a = [node("a0", -40.0, 3.075), node("a1", 40.0, 3.075)];
    let b = [node("b0", -40.0, 5.475), node("b1", 40.0, 5.475)];
    let ped =
        [node("p0", 10.0, -10.0), node("p1", 14.0, -10.0), node("p2", 14.0, -4.0), node("p3", 10.0, -4.0)];
    let (y0, y1) = (-11.925, 6.075);
    let seg = [node("s0", -50.0, y0), node("s1", 0.0, y0), node("s2", 0.0, y1), node("s3", -50.0, y1)];
    let lane = [node("l0", -10.0, y0), node("l1", 50.0, y0), node("l2", 50.0, y1), node("l3", -10.0, y1)];
    json!({
        "version": "1.3",
        "node": nodes,
        "line": [{"token": "line_a", "node_tokens": a}, {"token": "line_b", "node_tokens": b}],
        "polygon": [
            {"token": "poly_ped", "exterior_node_tokens": ped, "holes": []},
            {"token": "poly_seg", "exterior_node_tokens": seg, "holes": []},
            {"token": "poly_lane", "exterior_node_tokens": lane, "holes": []},
        ],
        "drivable_area": [{"token": "da", "polygon_tokens": ["poly_seg", "poly_lane"]}],
        "road_segment": [{"token": "rs", "polygon_token": "poly_seg", "is_intersection": false}],
        "lane": [{"token": "ln", "polygon_token": "poly_lane"}],
        "ped_crossing": [{"token": "pc", "polygon_token": "poly_ped"}],
        "road_divider": [{"token": "rd", "line_token": "line_a"}],
        "lane_divider": [{"token": "ld", "line_token": "line_b", "lane_divider_segments": []}],
        "walkway": [], "stop_line": [], "carpark_area": [], "road_block": [], "traffic_light": [],
        "canvas_edge": [2000.0, 2000.0], "arcline_path_3": {}, "lane_connector": [], "connectivity": {},
    })
}

fn write_json(path: &Path, v: &Value) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

#[test]
fn hand_made_map_gives_known_cells() {
    let dir = tempfile::tempdir().unwrap();
    let path = MapExpansion::path_for(dir.path(), "test-town");
    write_json(&path, &hand_made_map());
    let map = MapExpansion::read(&path).unwrap().to_map_geometry();
    assert_eq!((map.dividers.len(), map.ped_crossing_lines.len(), map.boundary_areas.len()), (2, 2, 2));

    let grid = GridSpec::MAP_SETTING;
    let gt = rasterize_ego_patch(&map, &EGO, &grid, &RasterOptions::default()).unwrap();
    assert_eq!((gt.rows, gt.cols), (200, 400));
    let at = |r: usize, c: usize| gt.label_at(r, c).unwrap();
    let column = |c: usize, rows: std::ops::RangeInclusive<usize>| rows.map(|r| at(r, c)).collect::<Vec<_>>();

    // Divider A: vertex row 120, OpenCV thickness 5 = rows 117..=123.
    assert_eq!(column(200, 115..=125), vec![0, 0, 1, 1, 1, 1, 1, 1, 1, 0, 0]);
    // Resampling every 1 m from x = -30 ends at x = 29 (col 393): the line reaches col 396,
    // the last partial metre (cols 397..399) stays empty, as in HDMapNet.
    assert_eq!(at(120, 396), 1);
    assert_eq!(at(120, 397), 0);
    assert_eq!(at(120, 0), 1);

    // Divider B (row 136) lies within the boundary's 9-thick filter (rows 135..=145): only
    // rows 133..=134 survive; the boundary (vertex row 140) covers rows 137..=143.
    assert_eq!(column(200, 131..=145), vec![0, 0, 1, 1, 0, 0, 3, 3, 3, 3, 3, 3, 3, 0, 0]);
    // The other boundary: vertex row 20, rows 17..=23.
    assert_eq!(column(200, 15..=25), vec![0, 0, 3, 3, 3, 3, 3, 3, 3, 0, 0]);
    // No boundary at the seam of the two polygons (x = 0 and x = -10) nor at the patch edge.
    assert_eq!(at(80, 200), 0);
    assert_eq!(at(80, 133), 0);
    assert_eq!(at(80, 0), 0);
    assert_eq!(at(80, 399), 0);

    // Pedestrian crossing: the two 6 m edges only. Edge x = 14 (col 293) runs y -10 → -4 and
    // is resampled to y -10..-5 (rows 33..66, drawn 30..=69); edge x = 10 (col 266) runs
    // y -4 → -10, resampled to y -4..-9 (rows 73..40, drawn 37..=76).
    assert_eq!(at(50, 293), 2);
    assert_eq!(at(50, 266), 2);
    assert_eq!(at(50, 280), 0, "the crossing's inside is not a line");
    assert_eq!(at(69, 293), 2);
    assert_eq!(at(71, 293), 0);
    assert_eq!(at(76, 266), 2);
    assert_eq!(at(34, 266), 0);
    // The 4 m edges (rows 33 and 73 between the columns) are not drawn.
    assert_eq!(at(33, 280), 0);
    assert_eq!(at(73, 280), 0);

    // Masks are disjoint and their union is the label raster.
    for (i, &l) in gt.labels.iter().enumerate() {
        let set: Vec<u8> =
            MapClass::ALL.iter().filter(|c| gt.masks[c.mask_index()][i] != 0).map(|c| *c as u8).collect();
        assert_eq!(set, if l == 0 { vec![] } else { vec![l] });
    }

    // A thicker line setting widens divider A to OpenCV's thickness 9 (rows 115..=125).
    let thick = RasterOptions { thickness_px: 9, ..Default::default() };
    let gt9 = rasterize_ego_patch(&map, &EGO, &grid, &thick).unwrap();
    assert_eq!(
        (114..=126).map(|r| gt9.label_at(r, 200).unwrap()).collect::<Vec<_>>(),
        vec![0, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 0]
    );

    // The world-rectangle variant: the same divider A in a world rectangle at 0.5 m.
    let rect = Rect { x_min: 470.0, y_min: 285.0, x_max: 530.0, y_max: 315.0 };
    let (world_gt, wgrid, centre) =
        rasterize_world_rect(&map, &rect, 0.5, &RasterOptions::default()).unwrap();
    assert_eq!((wgrid.rows(), wgrid.cols(), centre.x_m, centre.y_m), (60, 120, 500.0, 300.0));
    // World y = 303.075 → grid y 3.075 → row 36 (at 0.5 m).
    assert_eq!(world_gt.label_at(36, 60), Some(1));
}

/// A small nuScenes-layout dataset: one scene with two keyframes, LIDAR_TOP sweeps between
/// them, a front camera, one car and one pedestrian.
fn write_dataset(root: &Path) {
    let v = root.join("v1.0-test");
    let lidar_cs = "cs_lidar";
    let cam_cs = "cs_cam";
    // LIDAR_TOP readings: s0, s1, k0 (sample A), s2, s3, k1 (sample B).
    let lidar = [
        ("s0", "A", false, 0),
        ("s1", "A", false, 50_000),
        ("k0", "A", true, 100_000),
        ("s2", "B", false, 150_000),
        ("s3", "B", false, 200_000),
        ("k1", "B", true, 250_000),
    ];
    let mut sample_data = Vec::new();
    let mut ego_pose = Vec::new();
    for (i, (tok, sample, key, t)) in lidar.iter().enumerate() {
        let folder = if *key { "samples" } else { "sweeps" };
        let filename = format!("{folder}/LIDAR_TOP/{tok}.pcd.bin");
        // Two points per sweep, x = i.
        let mut bytes = Vec::new();
        for p in [[i as f32, 1.0, 0.5, 10.0, 3.0], [i as f32, -1.0, 0.5, 20.0, 7.0]] {
            for f in p {
                bytes.extend_from_slice(&f.to_le_bytes());
            }
        }
        std::fs::create_dir_all(root.join(folder).join("LIDAR_TOP")).unwrap();
        std::fs::write(root.join(&filename), bytes).unwrap();
        sample_data.push(json!({
            "token": tok, "sample_token": sample, "ego_pose_token": format!("ep_{tok}"),
            "calibrated_sensor_token": lidar_cs, "timestamp": 1_000_000 + t, "fileformat": "pcd",
            "is_key_frame": key, "height": 0, "width": 0, "filename": filename,
            "prev": if i == 0 { String::new() } else { lidar[i - 1].0.to_string() },
            "next": lidar.get(i + 1).map(|n| n.0.to_string()).unwrap_or_default(),
        }));
        // The ego drives along world x at 10 m/s from (500, 300).
        ego_pose.push(json!({"token": format!("ep_{tok}"), "timestamp": 1_000_000 + t,
            "rotation": [1.0, 0.0, 0.0, 0.0], "translation": [500.0 + *t as f64 * 1e-5, 300.0, 0.0]}));
    }
    for (tok, sample, t) in [("c0", "A", 100_000), ("c1", "B", 250_000)] {
        sample_data.push(json!({
            "token": tok, "sample_token": sample, "ego_pose_token": format!("ep_{tok}"),
            "calibrated_sensor_token": cam_cs, "timestamp": 1_000_000 + t, "fileformat": "jpg",
            "is_key_frame": true, "height": 256, "width": 704, "filename": format!("samples/CAM_FRONT/{tok}.jpg"),
            "prev": "", "next": "",
        }));
        ego_pose.push(json!({"token": format!("ep_{tok}"), "timestamp": 1_000_000 + t,
            "rotation": [1.0, 0.0, 0.0, 0.0], "translation": [500.0 + t as f64 * 1e-5, 300.0, 0.0]}));
    }
    let tables = [
        (
            "scene",
            json!([{"token": "sc", "name": "scene-0001", "description": "", "log_token": "lg",
            "nbr_samples": 2, "first_sample_token": "A", "last_sample_token": "B"}]),
        ),
        (
            "sample",
            json!([
            {"token": "A", "timestamp": 1_100_000, "scene_token": "sc", "prev": "", "next": "B"},
            {"token": "B", "timestamp": 1_250_000, "scene_token": "sc", "prev": "A", "next": ""}]),
        ),
        ("sample_data", Value::Array(sample_data)),
        ("ego_pose", Value::Array(ego_pose)),
        (
            "calibrated_sensor",
            json!([
            {"token": lidar_cs, "sensor_token": "sn_lidar", "translation": [0.9, 0.0, 1.8],
             "rotation": [std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, -std::f64::consts::FRAC_1_SQRT_2], "camera_intrinsic": []},
            {"token": cam_cs, "sensor_token": "sn_cam", "translation": [1.7, 0.0, 1.5],
             "rotation": [0.5, -0.5, 0.5, -0.5],
             "camera_intrinsic": [[500.0, 0.0, 352.0], [0.0, 500.0, 128.0], [0.0, 0.0, 1.0]]}]),
        ),
        (
            "sensor",
            json!([{"token": "sn_lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
            {"token": "sn_cam", "channel": "CAM_FRONT", "modality": "camera"}]),
        ),
        (
            "log",
            json!([{"token": "lg", "logfile": "test", "vehicle": "v", "date_captured": "2024-01-01",
            "location": "test-town"}]),
        ),
        ("map", json!([{"token": "mp", "log_tokens": ["lg"], "category": "semantic_prior", "filename": ""}])),
        (
            "sample_annotation",
            json!([
            {"token": "an_car", "sample_token": "B", "instance_token": "in_car", "visibility_token": "4",
             "attribute_tokens": [], "translation": [512.5, 296.0, 0.8], "size": [2.0, 4.0, 1.6],
             "rotation": [1.0, 0.0, 0.0, 0.0], "prev": "", "next": "", "num_lidar_pts": 10, "num_radar_pts": 0},
            {"token": "an_ped", "sample_token": "B", "instance_token": "in_ped", "visibility_token": "4",
             "attribute_tokens": [], "translation": [505.0, 305.0, 0.8], "size": [0.6, 0.6, 1.7],
             "rotation": [1.0, 0.0, 0.0, 0.0], "prev": "", "next": "", "num_lidar_pts": 3, "num_radar_pts": 0}]),
        ),
        (
            "instance",
            json!([
            {"token": "in_car", "category_token": "ct_car", "nbr_annotations": 1,
             "first_annotation_token": "an_car", "last_annotation_token": "an_car"},
            {"token": "in_ped", "category_token": "ct_ped", "nbr_annotations": 1,
             "first_annotation_token": "an_ped", "last_annotation_token": "an_ped"}]),
        ),
        (
            "category",
            json!([{"token": "ct_car", "name": "vehicle.car", "description": ""},
            {"token": "ct_ped", "name": "human.pedestrian.adult", "description": ""}]),
        ),
    ];
    for (name, value) in tables {
        write_json(&v.join(format!("{name}.json")), &value);
    }
    write_json(&MapExpansion::path_for(root, "test-town"), &hand_made_map());
}

#[test]
fn hand_made_dataset_loads_frames_sweeps_cameras_and_boxes() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let ds = NuScenesDataset::open(dir.path(), "v1.0-test").unwrap();
    assert_eq!(ds.scene_names(), vec!["scene-0001".to_string()]);
    let frames = ds.scene_frames("scene-0001").unwrap();
    assert_eq!(frames.len(), 2);
    let b = &frames[1];
    assert_eq!((b.token.as_str(), b.location.as_str()), ("B", "test-town"));
    // Keyframe first, then the two sweeps before it, through sample_data.prev.
    let names: Vec<String> =
        b.sweeps.iter().map(|s| s.path.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, vec!["k1.pcd.bin", "s3.pcd.bin", "s2.pcd.bin"]);
    assert!(b.sweeps[0].is_key_frame && !b.sweeps[1].is_key_frame);
    assert!((b.sweeps[0].timestamp_s - 1.25).abs() < 1e-9 && (b.sweeps[2].timestamp_s - 1.15).abs() < 1e-9);
    // Each sweep carries the ego pose at its own time: 1 m apart over 0.1 s at 10 m/s.
    let dx = b.sweeps[0].world_from_ego.translation_m()[0] - b.sweeps[2].world_from_ego.translation_m()[0];
    assert!((dx - 1.0).abs() < 1e-9, "{dx}");
    // LiDAR extrinsics: 0.9 m forward, 1.8 m up, yawed -90°: sensor x → ego -y.
    let p = b.sweeps[0].ego_from_sensor.transform_point([1.0, 0.0, 0.0]);
    assert!((p[0] - 0.9).abs() < 1e-9 && (p[1] + 1.0).abs() < 1e-9 && (p[2] - 1.8).abs() < 1e-9, "{p:?}");
    // Camera.
    assert_eq!(b.cameras.len(), 1);
    assert_eq!(b.cameras[0].channel, "CAM_FRONT");
    assert_eq!(b.cameras[0].intrinsics[0][2], 352.0);
    assert_eq!((b.cameras[0].width_px, b.cameras[0].height_px), (704, 256));
    // Boxes: nuScenes size is (w, l, h).
    assert_eq!(b.boxes.len(), 2);
    let car = b.boxes.iter().find(|x| x.category == "vehicle.car").unwrap();
    assert_eq!((car.length_m, car.width_m), (4.0, 2.0));
    // The first keyframe has only the two earlier sweeps there are.
    assert_eq!(frames[0].sweeps.len(), 3);

    // A training sample with map and vehicle ground truth and the points read.
    let map = ds.map_geometry("test-town").unwrap();
    let opts = SampleOptions { vehicle_grid: Some(GridSpec::VEHICLE_SETTING_1), ..Default::default() };
    let s = TrainingSample::load(b, Some(&map), &opts).unwrap();
    assert_eq!(s.sweeps.len(), 3);
    assert_eq!(s.sweeps[1].points_in_sensor.points[0].x_m, 4.0);
    assert_eq!(s.sweeps[0].points_in_sensor.ring, vec![3, 7]);
    let gt = s.map.unwrap();
    assert!(
        gt.count(MapClass::Divider) > 0
            && gt.count(MapClass::Boundary) > 0
            && gt.count(MapClass::PedCrossing) > 0
    );
    // The car (4 m x 2 m at 0.25 m = 16 x 8 cells) is the only vehicle; the ego is at
    // world x 502.5 here, so the car centre sits at ego (10, -4).
    let veh = s.vehicles.unwrap();
    assert_eq!(veh.iter().filter(|&&v| v == 1).count(), 128);
    let g = GridSpec::VEHICLE_SETTING_1;
    let (r, c) = g.cell_of(10.0, -4.0, 0.0).unwrap();
    assert_eq!(veh[r * g.cols() + c], 1);
}

fn expect_error(root: &Path, must_contain: &[&str]) {
    let e = NuScenesDataset::open(root, "v1.0-test").expect_err("expected an error").to_string();
    for s in must_contain {
        assert!(e.contains(s), "error {e:?} should contain {s:?}");
    }
}

#[test]
fn missing_table_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    std::fs::remove_file(dir.path().join("v1.0-test/ego_pose.json")).unwrap();
    expect_error(dir.path(), &["ego_pose.json", "missing table ego_pose"]);
}

#[test]
fn dangling_token_names_file_record_and_token() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let path = dir.path().join("v1.0-test/sample_data.json");
    let mut sd: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    sd[3]["ego_pose_token"] = json!("0123456789abcdef0123456789abcdef");
    write_json(&path, &sd);
    expect_error(
        dir.path(),
        &[
            "sample_data.json",
            "sample_data s2",
            "ego_pose_token",
            "0123456789abcdef0123456789abcdef",
            "ego_pose.json",
        ],
    );

    // A broken prev link too.
    write_dataset(dir.path());
    let mut sd: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    sd[5]["prev"] = json!("no-such-sweep");
    write_json(&path, &sd);
    expect_error(dir.path(), &["sample_data.json", "sample_data k1", "prev", "no-such-sweep"]);
}

#[test]
fn map_polygon_with_unknown_node_names_file_polygon_and_node() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("maps/expansion/test-town.json");
    let mut map = hand_made_map();
    map["polygon"][1]["exterior_node_tokens"][2] = json!("ghost-node");
    write_json(&path, &map);
    let e = MapExpansion::read(&path).unwrap_err().to_string();
    for s in ["test-town.json", "polygon poly_seg", "exterior_node_tokens[2]", "ghost-node"] {
        assert!(e.contains(s), "error {e:?} should contain {s:?}");
    }
    // A line record naming an unknown line.
    let mut map = hand_made_map();
    map["lane_divider"][0]["line_token"] = json!("ghost-line");
    write_json(&path, &map);
    let e = MapExpansion::read(&path).unwrap_err().to_string();
    assert!(e.contains("lane_divider ld") && e.contains("ghost-line"), "{e}");
}
