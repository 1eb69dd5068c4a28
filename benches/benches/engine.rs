//! Engine inference (`Engine::run_logits`, the bare model run through the SDK) per student
//! configuration, precision and thread count, on one pillarized 34,688-point sweep.
//!
//! Models are exported untrained once and cached under the target directory. The paper's
//! large models take seconds per frame on a 2-core CPU: `vehicle_setting_2` runs at 2 threads
//! only, and `map_setting` (about 600 GMAC) only with `LIDAR2MAP_BENCH_LARGE=1`; use
//! `lidar2map bench` for full tables. Run: `cargo bench -p lidar2map-benches --bench engine`.

use std::path::Path;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use lidar2map::engine::Engine;
use lidar2map::pillars::pillarize;
use lidar2map::points::Point;
use lidar2map_benches::lidar_pattern::spinning_lidar_sweep;
use lidar2map_benches::models::exported;
use lidar2map_export::model::StudentConfig;

/// Height of the sensor above the ego origin (ground), metres (nuScenes LIDAR_TOP: 1.84 m).
const SENSOR_HEIGHT_M: f32 = 1.84;

fn points_in_ego() -> Vec<Point> {
    let mut points = spinning_lidar_sweep(34_688, 32, SENSOR_HEIGHT_M, 7);
    for p in &mut points {
        p.z_m += SENSOR_HEIGHT_M;
    }
    points
}

fn bench(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let large = std::env::var_os("LIDAR2MAP_BENCH_LARGE").is_some();
    // (name, config, thread counts)
    let mut configs: Vec<(&str, StudentConfig, &[usize])> = vec![
        ("edge", StudentConfig::edge(), &[1, 2]),
        ("cpu_small", StudentConfig::cpu_small(), &[1, 2]),
        ("vehicle_setting_2", StudentConfig::vehicle_setting_2(), &[2]),
    ];
    if large {
        configs.push(("map_setting", StudentConfig::map_setting(), &[2]));
    }
    let points = points_in_ego();
    let mut group = c.benchmark_group("engine");
    for (name, config, threads) in configs {
        let models = exported(root, name, &config).expect("export of an untrained student");
        let pillars = pillarize(&points, &config.grid).expect("synthetic sweep pillarizes");
        let slow = name != "edge" && name != "cpu_small";
        group.sample_size(10);
        group.warm_up_time(Duration::from_millis(if slow { 100 } else { 500 }));
        group.measurement_time(Duration::from_secs(if slow { 1 } else { 3 }));
        for (precision, path) in [("fp32", &models.fp32), ("fp16", &models.fp16)] {
            for &t in threads {
                let engine = Engine::builder(path).with_threads(t).commit().expect("engine loads the export");
                group.bench_function(format!("{name}/{precision}/{t}_threads"), |b| {
                    b.iter(|| engine.run_logits(std::hint::black_box(&pillars)).map(|l| l.len()).unwrap_or(0))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
