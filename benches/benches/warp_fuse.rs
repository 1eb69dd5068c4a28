//! Warp + fuse of one map-setting local map (400 x 200 cells, 4 classes) into a global map on
//! one core, for f16 and f32 storage; and the memory a straight 1 km drive takes with f16.
//!
//! `cargo bench -p lidar2map-benches --bench warp_fuse`

use criterion::Criterion;
use lidar2map::global_map::{GlobalMap, GlobalMapConfig, LocalMapView, Storage};
use lidar2map::pose::Pose;
use lidar2map::GridSpec;

/// A softmax-like local map: smooth class fields, probabilities summing to 1.
fn local_map(grid: &GridSpec) -> Vec<f32> {
    let (rows, cols) = (grid.rows(), grid.cols());
    let cells = rows * cols;
    let mut p = vec![0.0f32; 4 * cells];
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = grid.cell_centre_m(r, c);
            let logits = [1.0, (x * 0.7).sin() * 2.0, (y * 1.1).cos() * 2.0, ((x + y) * 0.3).sin() * 2.0];
            let e: Vec<f32> = logits.iter().map(|l| l.exp()).collect();
            let s: f32 = e.iter().sum();
            for k in 0..4 {
                p[k * cells + r * cols + c] = e[k] / s;
            }
        }
    }
    p
}

/// Poses on a 20 m circle with headings at all angles, so the map stays bounded.
fn poses() -> Vec<Pose> {
    (0..16)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 16.0;
            Pose::from_xy_yaw(500.0 + 20.0 * a.cos(), 300.0 + 20.0 * a.sin(), a + 0.3)
        })
        .collect()
}

fn bench_warp_fuse(c: &mut Criterion) {
    let one_core = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a rayon pool");
    let grid = GridSpec::MAP_SETTING;
    let p = local_map(&grid);
    let view = LocalMapView::new(&grid, 4, &p).expect("a valid local map");
    let poses = poses();
    for storage in [Storage::F16, Storage::F32] {
        let mut map = GlobalMap::new(GlobalMapConfig { storage, ..GlobalMapConfig::map_setting() })
            .expect("a valid config");
        for pose in &poses {
            map.integrate(view, pose).expect("integrate");
        }
        let mut i = 0;
        c.bench_function(&format!("warp_fuse_400x200x4_{storage:?}_1core"), |b| {
            b.iter(|| {
                i = (i + 1) % poses.len();
                one_core.install(|| map.integrate(view, &poses[i]).expect("integrate"))
            })
        });
    }
}

/// Memory of a straight 1 km drive at 2 Hz and 10 m/s (a keyframe every 5 m), f16 storage.
fn report_memory_per_km() {
    let grid = GridSpec::MAP_SETTING;
    let p = local_map(&grid);
    let view = LocalMapView::new(&grid, 4, &p).expect("a valid local map");
    for (name, heading) in [("along x", 0.0f64), ("diagonal", std::f64::consts::FRAC_PI_4)] {
        let mut map = GlobalMap::new(GlobalMapConfig::map_setting()).expect("a valid config");
        for k in 0..=200 {
            let s = k as f64 * 5.0;
            let pose = Pose::from_xy_yaw(1000.0 + s * heading.cos(), 2000.0 + s * heading.sin(), heading);
            map.integrate(view, &pose).expect("integrate");
        }
        println!(
            "memory per km (f16, 256x256 tiles of 0.15 m, straight drive {name}): {} tiles, {:.1} MiB",
            map.tile_count(),
            map.resident_bytes() as f64 / (1024.0 * 1024.0)
        );
    }
}

fn main() {
    report_memory_per_km();
    let mut c = Criterion::default().configure_from_args();
    bench_warp_fuse(&mut c);
    c.final_summary();
}
