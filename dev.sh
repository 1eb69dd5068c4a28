#!/usr/bin/env bash
# The two commands of the README:
#   ./dev.sh demo [--out DIR]   the main job, end to end
#   ./dev.sh test               the whole test suite
set -euo pipefail
cd "$(dirname "$0")"
cmd=${1:-help}
shift || true
case "$cmd" in
  demo)
    # Until `lidar2map demo` (generate -> train -> export -> map) lands, the main job is one
    # end-to-end frame: export the CPU student with the project's exporter (untrained weights
    # until training lands) and run it in the SDK (FP16) on the real nuScenes sample.
    scripts/provision-ort.sh
    cargo build --release --locked -p lidar2map-cli
    out=out/demo
    mkdir -p "$out"
    sample=../shared/data/nuscenes-sample/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin
    # nuScenes lidar2ego of that sample (info.json), row-major 4 x 4.
    lidar2ego=0.0020332718,0.9997040629,0.0242417213,0.9437130094,-0.9999805093,0.0021756571,-0.0058486392,0,-0.0058996500,-0.0242293589,0.9996890426,1.8402299881,0,0,0,1
    target/release/lidar2map export --preset cpu_small --untrained --out "$out/model"
    target/release/lidar2map infer --model "$out/model/student.fp16.onnx" --points "$sample" \
      --format nuscenes --ego-from-sensor "$lidar2ego" --out "$out/local_map.png" --labels "$out/labels.png"
    ;;
  test)
    scripts/provision-ort.sh
    cargo fmt --all -- --check
    cargo build --release --locked --workspace --all-targets
    cargo test --release --locked --workspace "$@"
    ;;
  *)
    echo "usage: ./dev.sh demo [--out DIR] | ./dev.sh test" >&2
    exit 2
    ;;
esac
