//! Throughput of the synthetic-world sensors (parry3d ray casting, rayon over rays):
//! one LIDAR_TOP sweep (34,688 rays) and one keyframe of six 704 x 256 cameras (1.08 M rays)
//! in a generated town. Criterion's throughput line gives rays per second.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lidar2map_export::data::synth::camera::{nuscenes_cameras, render, Lighting};
use lidar2map_export::data::synth::lidar::{simulate_sweep, LidarSpec};
use lidar2map_export::data::synth::snapshot::Snapshot;

fn sensors(c: &mut Criterion) {
    let snap = Snapshot::new(0, 0, (5, 5)).expect("town");
    let view = snap.view();
    let spec = LidarSpec::nuscenes_top();
    let world_from_lidar = snap.world_from_lidar();
    let mut g = c.benchmark_group("synth");
    g.sample_size(20);
    g.throughput(Throughput::Elements(spec.rays_per_sweep() as u64));
    g.bench_function("lidar_sweep", |b| b.iter(|| simulate_sweep(&spec, &view, &world_from_lidar, 1)));
    let cams = nuscenes_cameras(6, 704, 256);
    let light = Lighting { sun: [0.4, 0.3, 0.866], ambient: 0.4 };
    let rays: usize = cams.iter().map(|c| c.pixels()).sum();
    g.throughput(Throughput::Elements(rays as u64));
    g.sample_size(10);
    g.bench_function("six_cameras_704x256", |b| {
        b.iter(|| {
            for cam in &cams {
                let world_from_cam = snap.world_from_ego.then(&cam.ego_from_camera);
                std::hint::black_box(render(cam, &view, &world_from_cam, &light, 1));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, sensors);
criterion_main!(benches);
