//! Pillarization of 100k points on the map-setting grid (400 x 200 cells), on one core, with
//! f32 features and with f16 ones (what an FP16 model's engine writes).
//!
//! Target: at most 1 ms per frame. `lidar2map::pillars` uses no threads, so this measures
//! exactly one core. Run: `cargo bench -p lidar2map-benches --bench pillarize`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lidar2map::model_meta::Precision;
use lidar2map::pillars::Pillarizer;
use lidar2map::points::Point;
use lidar2map::GridSpec;
use lidar2map_benches::lidar_pattern::spinning_lidar_sweep;

/// Height of the sensor above the ego origin (ground), metres (nuScenes LIDAR_TOP: 1.84 m).
const SENSOR_HEIGHT_M: f32 = 1.84;

fn points_in_ego(num_points: usize, seed: u64) -> Vec<Point> {
    let mut points = spinning_lidar_sweep(num_points, 32, SENSOR_HEIGHT_M, seed);
    for p in &mut points {
        p.z_m += SENSOR_HEIGHT_M;
    }
    points
}

fn bench(c: &mut Criterion) {
    let points = points_in_ego(100_000, 7);
    let mut pillarizer = Pillarizer::new(GridSpec::MAP_SETTING).expect("map setting grid is valid");
    let stats = pillarizer.run(&points).expect("points inside the grid").stats;
    eprintln!(
        "pillarize input: {} points, {} kept in {} pillars, {} outside the grid",
        stats.points_in,
        stats.kept,
        pillarizer.run(&points).map(|p| p.num_pillars).unwrap_or(0),
        stats.dropped_outside_grid
    );
    let mut group = c.benchmark_group("pillarize");
    group.throughput(Throughput::Elements(points.len() as u64));
    group.bench_function("map_setting_100k_points_1_core", |b| {
        b.iter(|| pillarizer.run(std::hint::black_box(&points)).map(|p| p.num_pillars).unwrap_or(0))
    });
    let mut f16_pillarizer = Pillarizer::new(GridSpec::MAP_SETTING)
        .expect("map setting grid is valid")
        .with_feature_precision(Precision::Fp16);
    group.bench_function("map_setting_100k_points_1_core_f16_features", |b| {
        b.iter(|| f16_pillarizer.run(std::hint::black_box(&points)).map(|p| p.num_pillars).unwrap_or(0))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
