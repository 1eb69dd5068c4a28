//! What the CLI tests share: the shared data folder, the real nuScenes sweep, running the
//! binary.
// Each test file is its own crate and uses a part of these.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The shared data folder beside the repository (`LIDAR2MAP_SHARED_DIR` overrides it).
pub fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

/// The nuScenes sample's LIDAR_TOP sweep.
pub fn nuscenes_sweep() -> PathBuf {
    let dir = shared_dir().join("data/nuscenes-sample");
    std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().ends_with(".pcd.bin"))
        .unwrap()
}

/// Runs `lidar2map ARGS` with the extra environment `env`.
pub fn lidar2map(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lidar2map"));
    cmd.args(args);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

/// Standard output and error as text.
pub fn text(out: &Output) -> (String, String) {
    (String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
}
