//! The tree filter (the feature distillation's custom autodiff op) at the size of one
//! distillation level: B = 2, C = 64, a 100 x 200 grid, on Burn's autodiff `flex` CPU backend.
//!
//! - `mst_bfs`: edge distances read back, Borůvka MST and BFS ordering per batch item.
//! - `filter_forward`: the two-sweep filter and its normalisation, no gradient tracking.
//! - `filter_forward_backward`: forward plus backward with gradients for the features and the
//!   edge distances, which are recomputed from the guide each time (the guide requires
//!   gradients, as the student's second filter does).

use std::hint::black_box;

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use lidar2map_export::distill::tree_filter::{build_trees, grid_edge_distances, FilterGuide};

fn tree_filter(c: &mut Criterion) {
    let (b, ch, h, w) = (2, 64, 100, 200);
    let device = Device::flex().autodiff();
    let plain = Device::flex();
    let features = Tensor::<4>::random([b, ch, h, w], Distribution::Default, &device).require_grad();
    let guide = Tensor::<4>::random([b, ch, h, w], Distribution::Normal(0.0, 0.1), &device).require_grad();
    let mut g = c.benchmark_group("tree_filter_2x64x100x200");
    g.sample_size(10);

    let dist = grid_edge_distances(guide.clone().inner()).expect("distances");
    g.bench_function("mst_bfs", |bench| bench.iter(|| black_box(build_trees(&dist, h, w).expect("trees"))));

    let plain_guide = FilterGuide::from_features(guide.clone().inner(), 1.0).expect("guide");
    let plain_features = features.clone().inner().to_device(&plain);
    g.bench_function("filter_forward", |bench| {
        bench.iter(|| black_box(plain_guide.filter(plain_features.clone()).expect("filter")))
    });

    // The tree is fixed (as in training, where it is built once per step); the differentiable
    // edge distances are recomputed from the guide in every iteration.
    g.bench_function("filter_forward_backward", |bench| {
        bench.iter(|| {
            let tracked = FilterGuide::with_tree_of(&plain_guide, guide.clone(), 1.0).expect("guide");
            let out = tracked.filter(features.clone()).expect("filter");
            black_box(out.sum().backward())
        })
    });
    g.finish();
}

criterion_group!(benches, tree_filter);
criterion_main!(benches);
