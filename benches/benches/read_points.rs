//! Point-file reading speed on the real files of ../shared/data: a nuScenes `.pcd.bin` sweep
//! (34,688 points), a KITTI PCD (121,608 points) and an Argoverse 2 feather (99,229 points).
//!
//! `cargo bench -p lidar2map-benches --bench read_points`

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lidar2map::points::{read_points, PointFormat};

/// `../shared` beside the repository, or `LIDAR2MAP_SHARED_DIR`.
fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn bench_read_points(c: &mut Criterion) {
    let data = shared_dir().join("data");
    let files = [
        (
            "nuscenes_pcd_bin",
            data.join("nuscenes-sample/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__1532402927647951.pcd.bin"),
        ),
        ("kitti_pcd", data.join("pcd/0000000048.pcd")),
        ("av2_feather", data.join("av2-7fab2350/sensors/lidar/315966265259836000.feather")),
    ];
    let mut group = c.benchmark_group("read_points");
    for (label, path) in files {
        let format = match PointFormat::from_path(&path) {
            Ok(f) => f,
            Err(e) => panic!("{e}"),
        };
        let points = match read_points(&path, format) {
            Ok(cloud) => cloud.len(),
            Err(e) => panic!("{e}"),
        };
        group.throughput(Throughput::Elements(points as u64));
        group.bench_function(label, |b| b.iter(|| read_points(black_box(&path), format).map(|c| c.len())));
    }
    group.finish();
}

criterion_group!(benches, bench_read_points);
criterion_main!(benches);
