#!/usr/bin/env python3
"""The peer of `lidar2map bench`: what a user would write without the SDK.

    bench_baseline.py MODEL.onnx --points CLOUD.npy [--frames K] [--warmup W]
                      [--threads N] [--no-spin] [--provider cpu|cuda|tensorrt]
                      [--check-features FEATURES.npy --check-cells CELLS.npy]
                      [--features-out FEATURES.npy --cells-out CELLS.npy]

CLOUD.npy is `[N, 5]` float32: x, y, z (metres, ego frame), intensity, time lag (seconds),
already trimmed to the model's point budget. Each frame computes the 15 per-point features of
`sdk/src/pillars.rs` with numpy (grid from the model's `lidar2map.grid` metadata), runs the
model in Python onnxruntime (same intra-op threads and spinning as the SDK's session, one
inter-op thread) and takes a numpy softmax over classes and its argmax: the work of the SDK's
frame (pillarize + run + softmax / argmax). Prints one JSON line: the median of each stage and
of the frame over `--frames` timed frames after `--warmup` untimed ones (seconds).

`--check-features` / `--check-cells` compare this script's features and cell indices with the
SDK's (`.npy`, `[K, 15]` float32 and `[K]` int64) and add `check` to the JSON (max absolute
difference per column); `--features-out` / `--cells-out` write them. `--frames 0` only
computes (and checks or writes) the features.

Exit status 0 on success; 1 with the reason on stderr otherwise.
"""

import argparse
import json
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort

NUM_FEATURES = 15
PROVIDERS = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
}


class Grid:
    """The BEV grid of the model's metadata, in float32 as the SDK computes it."""

    def __init__(self, spec):
        f = np.float32
        self.x_min, self.x_max = f(spec["x_min_m"]), f(spec["x_max_m"])
        self.y_min, self.y_max = f(spec["y_min_m"]), f(spec["y_max_m"])
        self.z_min, self.z_max = f(spec["z_min_m"]), f(spec["z_max_m"])
        self.res = f(spec["resolution_m"])
        self.cols = int(np.round((self.x_max - self.x_min) / self.res))
        self.rows = int(np.round((self.y_max - self.y_min) / self.res))
        self.z_centre = f(0.5) * (self.z_min + self.z_max)


def point_features(cloud, grid):
    """The 15 features and the flat cell index of every kept point, in input order.

    Kept: all five channels finite, x, y, z inside the grid (upper bounds exclusive). Columns:
    x, y, z, intensity, time lag, pillar point count, point - pillar centroid (3), pillar
    centroid (3), point - cell centre (3; z: the middle of the single z bin).
    """
    finite = np.isfinite(cloud).all(axis=1)
    x, y, z = cloud[:, 0], cloud[:, 1], cloud[:, 2]
    with np.errstate(invalid="ignore"):
        c = (x - grid.x_min) / grid.res
        r = (y - grid.y_min) / grid.res
        inside = (
            finite
            & (z >= grid.z_min)
            & (z < grid.z_max)
            & (x < grid.x_max)
            & (y < grid.y_max)
            & (c >= 0)
            & (c < grid.cols)
            & (r >= 0)
            & (r < grid.rows)
        )
    pts = cloud[inside]
    col = np.floor(c[inside]).astype(np.int64)
    row = np.floor(r[inside]).astype(np.int64)
    cell = row * grid.cols + col
    cells = grid.rows * grid.cols
    count = np.bincount(cell, minlength=cells)
    n = count[cell].astype(np.float64)
    centroid = np.stack(
        [np.bincount(cell, weights=pts[:, k], minlength=cells)[cell] / n for k in range(3)], axis=1
    ).astype(np.float32)
    centre = np.stack(
        [
            grid.x_min + (col.astype(np.float32) + np.float32(0.5)) * grid.res,
            grid.y_min + (row.astype(np.float32) + np.float32(0.5)) * grid.res,
            np.full(len(pts), grid.z_centre, dtype=np.float32),
        ],
        axis=1,
    )
    xyz = pts[:, :3]
    features = np.concatenate(
        [pts[:, :5], n.astype(np.float32)[:, None], xyz - centroid, centroid, xyz - centre], axis=1
    )
    return np.ascontiguousarray(features, dtype=np.float32), cell


def softmax_argmax(logits):
    """Softmax over the class axis of `[1, classes, rows, cols]` logits, and its argmax."""
    l = logits[0].astype(np.float32, copy=False)
    e = np.exp(l - l.max(axis=0, keepdims=True))
    probabilities = e / e.sum(axis=0, keepdims=True)
    return probabilities, probabilities.argmax(axis=0).astype(np.uint8)


def session(args):
    options = ort.SessionOptions()
    options.inter_op_num_threads = 1
    if args.threads is not None:
        options.intra_op_num_threads = args.threads
    if args.no_spin:
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    provider = PROVIDERS[args.provider]
    if provider not in ort.get_available_providers():
        raise SystemExit(f"onnxruntime {ort.__version__} here has no {provider} (provider {args.provider})")
    return ort.InferenceSession(args.model, sess_options=options, providers=[provider])


def check(features, cell, args):
    """Differences from the SDK's features and cells, per column."""
    sdk_features = np.load(args.check_features)
    if sdk_features.shape != features.shape:
        raise SystemExit(
            f"{args.check_features}: shape {sdk_features.shape}, this script's features {features.shape}"
        )
    diff = np.abs(sdk_features.astype(np.float64) - features.astype(np.float64))
    per_column = diff.max(axis=0) if len(diff) else np.zeros(NUM_FEATURES)
    result = {
        "rows": int(features.shape[0]),
        "max_abs_diff": float(per_column.max()),
        "max_abs_diff_per_column": [float(v) for v in per_column],
    }
    if args.check_cells:
        sdk_cells = np.load(args.check_cells).reshape(-1)
        result["cells_equal"] = bool(sdk_cells.shape == cell.shape and (sdk_cells == cell).all())
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("--points", required=True, help="[N, 5] float32 .npy, ego frame, trimmed")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, help="intra-op threads (default: onnxruntime's)")
    parser.add_argument("--no-spin", action="store_true", help="no spinning of idle intra-op threads")
    parser.add_argument("--provider", default="cpu", choices=sorted(PROVIDERS))
    parser.add_argument("--check-features", help="the SDK's [K, 15] float32 features (.npy)")
    parser.add_argument("--check-cells", help="the SDK's [K] int64 cell indices (.npy)")
    parser.add_argument("--features-out", help="write this script's features here (.npy)")
    parser.add_argument("--cells-out", help="write this script's cell indices here (.npy)")
    args = parser.parse_args()
    if args.frames < 0 or args.warmup < 0:
        raise SystemExit("--frames and --warmup must be >= 0")

    cloud = np.load(args.points)
    if cloud.dtype != np.float32 or cloud.ndim != 2 or cloud.shape[1] != 5:
        raise SystemExit(f"{args.points}: expected [N, 5] float32, found {cloud.shape} {cloud.dtype}")
    sess = session(args)
    meta = sess.get_modelmeta().custom_metadata_map
    if "lidar2map.grid" not in meta or "lidar2map.precision" not in meta:
        raise SystemExit(f"{args.model}: no lidar2map.grid / lidar2map.precision metadata")
    grid = Grid(json.loads(meta["lidar2map.grid"]))
    half = meta["lidar2map.precision"] == "fp16"
    feature_type = np.float16 if half else np.float32
    names = [i.name for i in sess.get_inputs()]
    if names != ["point_features", "point_cell_index"]:
        raise SystemExit(f"{args.model}: inputs {names}, expected point_features, point_cell_index")

    features, cell = point_features(cloud, grid)
    if len(cell) == 0:
        raise SystemExit(f"{args.points}: no point inside the grid")
    result = {
        "model": args.model,
        "precision": meta["lidar2map.precision"],
        "points_given": int(cloud.shape[0]),
        "points_fed": int(len(cell)),
        "pillars": int(len(np.unique(cell))),
        "threads": args.threads,
        "spinning": not args.no_spin,
        "provider": args.provider,
        "frames": args.frames,
        "warmup": args.warmup,
        "onnxruntime": ort.__version__,
        "numpy": np.__version__,
    }
    if args.check_features:
        result["check"] = check(features, cell, args)
    if args.features_out:
        np.save(args.features_out, features)
    if args.cells_out:
        np.save(args.cells_out, cell)

    samples = []
    for i in range(args.warmup + args.frames if args.frames > 0 else 0):
        t0 = time.perf_counter()
        f, c = point_features(cloud, grid)
        feeds = {"point_features": f.astype(feature_type, copy=False), "point_cell_index": c[:, None]}
        t1 = time.perf_counter()
        (logits,) = sess.run(["logits"], feeds)
        t2 = time.perf_counter()
        _, labels = softmax_argmax(logits)
        t3 = time.perf_counter()
        if labels.shape != (grid.rows, grid.cols):
            raise SystemExit(f"{args.model}: labels {labels.shape}, grid {grid.rows} x {grid.cols}")
        if i >= args.warmup:
            samples.append((t1 - t0, t2 - t1, t3 - t2, t3 - t0))
    if samples:
        median = lambda k: statistics.median(s[k] for s in samples)
        result["median_s"] = {
            "features": median(0),
            "run": median(1),
            "softmax_argmax": median(2),
            "frame": median(3),
        }
        result["fps"] = 1.0 / median(3) if median(3) > 0 else None
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
