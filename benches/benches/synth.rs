//! Throughput of the synthetic-world sensors (parry3d ray casting, rayon over rays):
//! one LIDAR_TOP sweep (34,688 rays) and one keyframe of six 704 x 256 cameras (1.08 M rays)
//! in a generated town. Criterion's throughput line gives rays per second (wall clock). When
//! other processes share the cores, wall-clock rates fall; the bench therefore also prints rays
//! per CPU-second of this process (from `/proc/self/stat`), which times the number of free
//! cores gives what an idle machine reaches.

use criterion::{criterion_group, Criterion, Throughput};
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

/// User + system CPU seconds of this process so far (Linux; `None` elsewhere).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which is in parentheses): utime is the 12th, stime the 13th.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn cpu_report() {
    let snap = Snapshot::new(0, 0, (5, 5)).expect("town");
    let view = snap.view();
    let spec = LidarSpec::nuscenes_top();
    let world_from_lidar = snap.world_from_lidar();
    let cams = nuscenes_cameras(6, 704, 256);
    let light = Lighting { sun: [0.4, 0.3, 0.866], ambient: 0.4 };
    let threads = rayon::current_num_threads();
    let (Some(c0), t0) = (cpu_seconds(), std::time::Instant::now()) else { return };
    let sweeps = 60;
    for k in 0..sweeps {
        std::hint::black_box(simulate_sweep(&spec, &view, &world_from_lidar, k));
    }
    let (Some(c1), wall) = (cpu_seconds(), t0.elapsed().as_secs_f64()) else { return };
    let rays = (sweeps as usize * spec.rays_per_sweep()) as f64;
    println!(
        "synth/lidar: {:.2} M rays per CPU-second; {:.2} M rays/s wall on {threads} threads",
        rays / (c1 - c0) / 1e6,
        rays / wall / 1e6
    );
    let t0 = std::time::Instant::now();
    let keyframes = 3;
    for _ in 0..keyframes {
        for cam in &cams {
            let world_from_cam = snap.world_from_ego.then(&cam.ego_from_camera);
            std::hint::black_box(render(cam, &view, &world_from_cam, &light, 1));
        }
    }
    let (Some(c2), wall) = (cpu_seconds(), t0.elapsed().as_secs_f64()) else { return };
    println!(
        "synth/cameras: {:.2} CPU-seconds per keyframe of six 704 x 256 images; {:.2} s wall on {threads} threads",
        (c2 - c1) / keyframes as f64,
        wall / keyframes as f64
    );
}

criterion_group!(benches, sensors);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    cpu_report();
}
