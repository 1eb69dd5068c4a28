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
    cargo fmt --all -- --check
    cargo clippy --release --locked --workspace --all-targets -- -D warnings
    RUSTDOCFLAGS="-D warnings" cargo doc --release --locked --workspace --no-deps
    cargo build --release --locked --workspace --all-targets
    cargo test --release --locked --workspace "$@"
    ;;
  *)
    echo "usage: ./dev.sh demo [--out DIR] | ./dev.sh test" >&2
    exit 2
    ;;
esac
