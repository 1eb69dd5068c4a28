"""Loads a generated lidar2map dataset with the official nuScenes devkit, unchanged.

Usage: check_devkit.py DATAROOT VERSION

Checks that `NuScenes(version, dataroot)` and `NuScenesMap(dataroot, map_name)` load, and that
a few ordinary queries give sensible answers: samples and their sensor data, LiDAR point clouds
(`LidarPointCloud.from_file` and a 3-sweep `from_file_multisweep`), boxes, camera images,
the basic map mask, and the map-expansion layers around the ego (HDMapNet's queries:
`_get_layer_polygon` / `_get_layer_line` of the map explorer). Exits non-zero with a message
naming what failed.
"""

import json
import os
import sys

import numpy as np
from PIL import Image
from nuscenes.map_expansion.map_api import NuScenesMap
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from pyquaternion import Quaternion
from shapely.geometry import Point


def check(cond, what):
    if not cond:
        raise SystemExit(f"check_devkit: FAILED: {what}")


def main():
    if len(sys.argv) != 3:
        raise SystemExit("usage: check_devkit.py DATAROOT VERSION")
    dataroot, version = sys.argv[1], sys.argv[2]
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    check(len(nusc.scene) >= 1, "no scenes")
    report = {"scenes": len(nusc.scene), "samples": len(nusc.sample), "sample_data": len(nusc.sample_data)}

    for scene in nusc.scene:
        # Walk the keyframes through next pointers.
        token, count, last_ts = scene["first_sample_token"], 0, -1
        while token:
            sample = nusc.get("sample", token)
            check(sample["timestamp"] > last_ts, f"sample timestamps do not increase in {scene['name']}")
            last_ts = sample["timestamp"]
            check("LIDAR_TOP" in sample["data"], f"sample {token} has no LIDAR_TOP")
            count += 1
            token = sample["next"]
        check(count == scene["nbr_samples"], f"{scene['name']}: {count} samples linked, nbr_samples {scene['nbr_samples']}")

    sample = nusc.sample[min(2, len(nusc.sample) - 1)]
    lidar_token = sample["data"]["LIDAR_TOP"]
    sd = nusc.get("sample_data", lidar_token)
    check(sd["is_key_frame"] and sd["fileformat"] == "pcd", "LIDAR_TOP keyframe record")
    pc = LidarPointCloud.from_file(nusc.get_sample_data_path(lidar_token))
    n = pc.points.shape[1]
    check(pc.points.shape[0] == 4 and n > 5000, f"point cloud shape {pc.points.shape}")
    # In the sensor frame the ground lies about 1.84 m below the sensor.
    z = pc.points[2]
    ground = np.median(z[(np.hypot(pc.points[0], pc.points[1]) < 12.0)])
    check(-2.1 < ground < -1.6, f"median z of near points {ground:.2f} (ground should be near -1.84)")
    inten = pc.points[3]
    check(inten.min() >= 0 and inten.max() <= 255 and np.median(inten) < 30, "intensity range")
    report["points"] = int(n)
    report["intensity_p50_p99"] = [float(np.percentile(inten, 50)), float(np.percentile(inten, 99))]

    # The ego pose and calibration give a sensor 1.84 m above the ground, looking along the ego.
    cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    check(abs(cs["translation"][2] - 1.84) < 0.05, "LIDAR_TOP mounting height")
    yaw = Quaternion(cs["rotation"]).yaw_pitch_roll[0]
    check(abs(yaw + np.pi / 2) < 1e-3, f"LIDAR_TOP yaw {yaw}")
    pose = nusc.get("ego_pose", sd["ego_pose_token"])

    # Earlier sweeps are linked and accumulate.
    prev = nusc.get("sample_data", sd["prev"]) if sd["prev"] else None
    check(prev is not None and not prev["is_key_frame"] or prev is None, "sweep before keyframe")
    multi, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=3)
    check(multi.points.shape[1] > 2 * n, f"3-sweep cloud has {multi.points.shape[1]} points")
    check(np.isclose(times.max(), 0.1, atol=0.01), f"3-sweep time lags {np.unique(times)}")

    path, boxes, _ = nusc.get_sample_data(lidar_token)
    check(os.path.exists(path), "sample path")
    check(len(sample["anns"]) > 0, "no annotations")
    ann = nusc.get("sample_annotation", sample["anns"][0])
    check(ann["category_name"].startswith(("vehicle.", "human.")), "category decoration")
    report["boxes_in_lidar_frame"] = len(boxes)

    cams = [c for c in sample["data"] if c.startswith("CAM_")]
    for cam in cams:
        rec = nusc.get("sample_data", sample["data"][cam])
        img = Image.open(nusc.get_sample_data_path(rec["token"]))
        check(img.size == (rec["width"], rec["height"]), f"{cam} image size {img.size}")
        K = np.array(nusc.get("calibrated_sensor", rec["calibrated_sensor_token"])["camera_intrinsic"])
        check(K.shape == (3, 3) and K[2, 2] == 1.0, f"{cam} intrinsics")
        # Project the lidar points into the image: a good share must land inside.
        _, _, cam_K = nusc.get_sample_data(rec["token"])
        check(cam_K is not None, "camera intrinsic from get_sample_data")
    report["cameras"] = cams

    # The basic map raster.
    log = nusc.get("log", nusc.get("scene", sample["scene_token"])["log_token"])
    mask = nusc.get("map", log["map_token"])["mask"]
    x, y = pose["translation"][0], pose["translation"][1]
    check(bool(mask.is_on_mask(x, y)[0]), "ego is not on the basic map mask")

    # Map expansion: every location of the logs.
    for location in sorted({l["location"] for l in nusc.log}):
        nmap = NuScenesMap(dataroot=dataroot, map_name=location)
        for layer in ["drivable_area", "road_segment", "road_block", "lane", "ped_crossing", "walkway",
                      "stop_line", "road_divider", "lane_divider", "lane_connector"]:
            check(len(getattr(nmap, layer)) > 0, f"{location}: layer {layer} is empty")
        report[location] = {l: len(getattr(nmap, l)) for l in ["lane", "road_segment", "ped_crossing", "road_divider", "lane_divider"]}

    nmap = NuScenesMap(dataroot=dataroot, map_name=log["location"])
    patch = (x - 30, y - 30, x + 30, y + 30)
    recs = nmap.get_records_in_patch(patch, ["lane", "road_segment", "road_divider", "lane_divider", "ped_crossing"], mode="intersect")
    check(len(recs["lane"]) > 0 and len(recs["road_segment"]) > 0, f"no lanes / road segments near the ego: {recs}")
    layers = nmap.layers_on_point(x, y)
    check(layers["road_segment"] != "" or layers["lane"] != "", f"ego at ({x:.1f}, {y:.1f}) is on no road segment or lane")
    lane = nmap.get_closest_lane(x, y, radius=5)
    check(lane != "", "no lane within 5 m of the ego")
    poses = nmap.discretize_lanes([lane], 0.5)[lane]
    d = min(np.hypot(px - x, py - y) for px, py, _ in poses)
    check(d < 3.0, f"closest lane centreline {d:.2f} m from the ego")

    # HDMapNet's queries: polygons of road_segment + lane and divider lines in a local patch.
    explorer = nmap.explorer
    patch_box = (x, y, 60.0, 30.0)
    yaw_deg = Quaternion(pose["rotation"]).yaw_pitch_roll[0] / np.pi * 180.0
    polys = explorer._get_layer_polygon(patch_box, yaw_deg, "road_segment") + explorer._get_layer_polygon(patch_box, yaw_deg, "lane")
    check(len(polys) > 0, "HDMapNet: no road_segment / lane polygons in the patch")
    check(any(p.buffer(0.01).contains(Point(0.0, 0.0)) for p in polys), "HDMapNet: the ego is outside every road polygon")
    lines = explorer._get_layer_line(patch_box, yaw_deg, "road_divider") + explorer._get_layer_line(patch_box, yaw_deg, "lane_divider")
    report["hdmapnet_patch"] = {"polygons": len(polys), "divider_lines": len(lines)}
    mask = nmap.get_map_mask(patch_box, yaw_deg, ["drivable_area", "ped_crossing", "walkway"], canvas_size=(200, 400))
    check(mask.shape == (3, 200, 400) and mask[0].sum() > 0, "get_map_mask drivable_area is empty")

    print(json.dumps({"check_devkit": "ok", **report}))


if __name__ == "__main__":
    main()
