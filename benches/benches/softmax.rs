//! Softmax over classes and argmax of one frame's logits ([`LocalMap::from_logits`]) on the
//! map-setting grid (4 classes x 200 x 400 cells) and the edge grid (4 x 60 x 120).
//! Run: `cargo bench -p lidar2map-benches --bench softmax`.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use lidar2map::local_map::LocalMap;
use lidar2map::model_meta::map_classes;
use lidar2map::GridSpec;

/// Deterministic logits in about [-4, 4): a small linear congruential sequence.
fn logits(len: usize) -> Vec<f32> {
    let mut state = 0x9E37_79B9_u32;
    (0..len)
        .map(|_| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 8) as f32 / (1u32 << 24) as f32 * 8.0 - 4.0
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let classes = map_classes();
    let mut group = c.benchmark_group("softmax_argmax");
    group.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    let edge = GridSpec { resolution_m: 0.5, ..GridSpec::MAP_SETTING };
    for (name, grid) in [("map_setting", GridSpec::MAP_SETTING), ("edge", edge)] {
        let values = logits(classes.len() * grid.cells());
        group.throughput(Throughput::Elements(grid.cells() as u64));
        group.bench_function(name, |b| {
            b.iter(|| {
                LocalMap::from_logits(grid, classes.clone(), std::hint::black_box(&values))
                    .map(|m| m.labels().len())
                    .unwrap_or(0)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
