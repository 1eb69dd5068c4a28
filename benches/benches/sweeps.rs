//! Accumulation of 3 sweeps x 35k points (a nuScenes HDL-32E keyframe and 2 earlier sweeps)
//! into the keyframe's ego frame, with the reference settings (2.2 m, 81,920 points).
//! Run: `cargo bench -p lidar2map-benches --bench sweeps`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lidar2map::model_meta::SweepSpec;
use lidar2map::pose::Pose;
use lidar2map::sweeps::{accumulate_sweeps_into, Accumulated, Sweep};
use lidar2map_benches::lidar_pattern::spinning_lidar_sweep;

fn bench(c: &mut Criterion) {
    let clouds: Vec<_> = (0..3).map(|i| spinning_lidar_sweep(35_000, 32, 1.84, 11 + i)).collect();
    let ego_from_sensor = Pose::from_translation_quaternion(
        [0.94, 0.0, 1.84],
        [std::f64::consts::FRAC_1_SQRT_2, 0.0, 0.0, -std::f64::consts::FRAC_1_SQRT_2],
    )
    .expect("a valid extrinsic");
    // The vehicle drives at 10 m/s and turns slightly; sweeps are 50 ms apart; the log's origin
    // is kilometres away, as in nuScenes.
    let sweeps: Vec<Sweep<'_>> = clouds
        .iter()
        .enumerate()
        .map(|(i, points)| Sweep {
            points_in_sensor: points,
            ego_from_sensor,
            world_from_ego: Pose::from_xy_yaw(1411.3 - 0.5 * i as f64, 2180.9, 0.3 - 0.01 * i as f64),
            timestamp_s: 1_532_402_927.647 - 0.05 * i as f64,
        })
        .collect();
    let mut out = Accumulated::default();
    accumulate_sweeps_into(&sweeps, &SweepSpec::REFERENCE, &mut out).expect("valid sweeps");
    eprintln!("sweeps: {:?}", out.stats);
    let mut group = c.benchmark_group("sweeps");
    group.throughput(Throughput::Elements(out.stats.points_read as u64));
    group.bench_function("3_sweeps_35k_points", |b| {
        b.iter(|| {
            accumulate_sweeps_into(std::hint::black_box(&sweeps), &SweepSpec::REFERENCE, &mut out)
                .map(|()| out.points_in_ego.len())
                .unwrap_or(0)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
