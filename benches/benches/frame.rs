//! The whole frame of the edge student on real data: read the nuScenes LIDAR_TOP sample
//! (34,688 points) → pillarize → run (2 threads) → softmax / argmax. The target is 35 FPS
//! (28.6 ms per frame). Run: `cargo bench -p lidar2map-benches --bench frame`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use lidar2map::engine::Engine;
use lidar2map::points::{read_points, PointFormat};
use lidar2map_benches::models::exported;
use lidar2map_export::model::StudentConfig;

fn shared_dir() -> PathBuf {
    std::env::var_os("LIDAR2MAP_SHARED_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared"))
}

fn sample_file() -> PathBuf {
    let dir = shared_dir().join("data/nuscenes-sample");
    std::fs::read_dir(&dir)
        .expect("shared nuScenes sample folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.to_string_lossy().ends_with(".pcd.bin"))
        .expect("a LIDAR_TOP .pcd.bin in the nuScenes sample")
}

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let file = sample_file();
    let mut group = c.benchmark_group("frame");
    group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    for (name, config) in [("edge", StudentConfig::edge()), ("cpu_small", StudentConfig::cpu_small())] {
        let models = exported(root, name, &config).expect("export of an untrained student");
        let engine = Engine::builder(&models.fp32).with_threads(2).commit().expect("engine loads the export");
        group.bench_function(format!("{name}/fp32/2_threads/nuscenes_sample"), |b| {
            b.iter(|| {
                let cloud = read_points(&file, PointFormat::NuScenesBin).expect("the sample reads");
                engine.infer_points(&cloud.points).map(|(m, _)| m.labels().len()).unwrap_or(0)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
