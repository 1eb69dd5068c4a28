#!/usr/bin/env bash
# The two commands of the README:
#   ./dev.sh demo [--out DIR]   the main job, end to end
#   ./dev.sh test               the whole test suite
#   ./dev.sh test-wgpu          only the training tests on Burn's wgpu backend (part of test)
set -euo pipefail
cd "$(dirname "$0")"
cmd=${1:-help}
shift || true
case "$cmd" in
  demo)
    # generate -> train (teacher + distillation) -> export FP32/FP16 -> SDK FP16 over the
    # validation scene -> global map; each stage cached in the output folder (default out/demo).
    scripts/provision-ort.sh
    # The test command's build, to the letter: one feature resolution for both commands, so
    # neither rebuilds what the other built (`-p lidar2map-cli` alone resolves other features
    # of Burn's graph than `--workspace --all-targets` and rebuilt it).
    cargo build --release --locked --workspace --all-targets
    target/release/lidar2map demo "$@"
    ;;
  test)
    scripts/provision-ort.sh
    scripts/provision-vulkan.sh
    cargo fmt --all -- --check
    # Lints and docs once, over every line the wgpu backend's code included: both check the
    # wgpu feature set and share its checked dependencies.
    cargo clippy --release --locked --workspace --all-targets --features lidar2map-export/wgpu -- -D warnings
    RUSTDOCFLAGS="-D warnings" cargo doc --release --locked --workspace --no-deps --features lidar2map-export/wgpu
    # The default build (the demo's, to the letter) and its tests.
    cargo build --release --locked --workspace --all-targets
    cargo test --release --locked --workspace "$@"
    # Training on the second backend, wgpu over Vulkan (Mesa's lavapipe without a GPU), against
    # Flex: the wgpu feature set builds Burn a second time beside the default build.
    cargo test --release --locked --workspace --features lidar2map-export/wgpu --test backend_wgpu
    ;;
  test-wgpu)
    # Only the tests on the wgpu backend (part of `test`).
    scripts/provision-ort.sh
    scripts/provision-vulkan.sh
    cargo test --release --locked --workspace --features lidar2map-export/wgpu --test backend_wgpu "$@"
    ;;
  *)
    echo "usage: ./dev.sh demo [--out DIR] | ./dev.sh test | ./dev.sh test-wgpu" >&2
    exit 2
    ;;
esac
