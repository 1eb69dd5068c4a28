//! Tests of the Burn operation against the host kernels and finite differences.

use burn::tensor::{Device, Tensor, TensorData};

use super::filter::{backward_batch, forward_batch, forward_item};
use super::test_rng::XorShift;
use super::*;

fn random(n: usize, rng: &mut XorShift, scale: f32) -> Vec<f32> {
    (0..n).map(|_| (rng.next_f32() * 2.0 - 1.0) * scale).collect()
}

fn tensor4(values: &[f32], shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values.to_vec(), shape), device)
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap()
}

/// Squared neighbour distances in f64, canonical edge order, one batch item `[C, H, W]`.
fn distances_f64(guide: &[f64], c: usize, h: usize, w: usize) -> Vec<f64> {
    let g = GridGraph::new(h, w);
    (0..g.num_edges())
        .map(|e| {
            let (a, b) = g.edge(e);
            (0..c).map(|k| (guide[k * h * w + a] - guide[k * h * w + b]).powi(2)).sum()
        })
        .collect()
}

#[test]
fn edge_distances_are_squared_neighbour_differences() {
    let mut rng = XorShift::new(1);
    let (b, c, h, w) = (2, 3, 4, 5);
    let guide = random(b * c * h * w, &mut rng, 1.0);
    let got = values(grid_edge_distances(tensor4(&guide, [b, c, h, w], &Device::flex())).unwrap());
    let g = GridGraph::new(h, w);
    assert_eq!(got.len(), b * g.num_edges());
    for bi in 0..b {
        let item: Vec<f64> = guide[bi * c * h * w..(bi + 1) * c * h * w].iter().map(|&v| v as f64).collect();
        let want = distances_f64(&item, c, h, w);
        for (e, want) in want.iter().enumerate() {
            assert!((got[bi * g.num_edges() + e] as f64 - want).abs() < 1e-5);
        }
    }
    assert!(grid_edge_distances(tensor4(&[1.0], [1, 1, 1, 1], &Device::flex())).is_err());
}

#[test]
fn burn_op_matches_host_kernel() {
    let mut rng = XorShift::new(2);
    let (b, c, h, w) = (2, 4, 5, 6);
    let device = Device::flex();
    let x = random(b * c * h * w, &mut rng, 1.0);
    let guide = tensor4(&random(b * 3 * h * w, &mut rng, 0.5), [b, 3, h, w], &device);
    let fg = FilterGuide::from_features(guide, 1.0).unwrap();
    let out = values(fg.filter(tensor4(&x, [b, c, h, w], &device)).unwrap());
    let d = values(fg.edge_dist.clone());
    let want = forward_batch(fg.trees.trees(), &d, &x, c);
    assert_eq!(out, want);
}

#[test]
fn rejects_mismatched_trees() {
    let device = Device::flex();
    let guide = Tensor::<4>::zeros([1, 2, 3, 3], &device);
    let fg = FilterGuide::from_features(guide, 1.0).unwrap();
    let wrong_batch = Tensor::<4>::zeros([2, 2, 3, 3], &device);
    assert!(fg.filter(wrong_batch).is_err());
    let wrong_grid = Tensor::<4>::zeros([1, 2, 3, 4], &device);
    assert!(fg.filter(wrong_grid).is_err());
}

/// Through Burn's autodiff: L = Σ r ⊙ TF(x, tree(g), dist(g)). The gradient w.r.t. x must equal
/// the host backward, and the gradient w.r.t. the guide g (through the differentiable edge
/// distances, Burn's own ops) must equal central differences of an f64 reference.
#[test]
fn autodiff_gradients_match_finite_differences() {
    let mut rng = XorShift::new(3);
    let (c, cg, h, w) = (3, 2, 4, 5);
    let device = Device::flex().autodiff();
    let x_host = random(c * h * w, &mut rng, 1.0);
    let g_host = random(cg * h * w, &mut rng, 0.6);
    let r_host = random(c * h * w, &mut rng, 1.0);

    let x = tensor4(&x_host, [1, c, h, w], &device).require_grad();
    let g = tensor4(&g_host, [1, cg, h, w], &device).require_grad();
    let r = tensor4(&r_host, [1, c, h, w], &device);
    let fg = FilterGuide::from_features(g.clone(), 1.0).unwrap();
    let tree = fg.trees.trees()[0].clone();
    let out = fg.filter(x.clone()).unwrap();
    let grads = (out * r).sum().backward();
    let gx = values(x.grad(&grads).unwrap());
    let gg = values(g.grad(&grads).unwrap());

    // Host backward for x.
    let d = values(fg.edge_dist.clone().inner());
    let (gx_host, _) = backward_batch(std::slice::from_ref(&tree), &d, &x_host, &r_host, c);
    for (a, b) in gx.iter().zip(&gx_host) {
        assert!((a - b).abs() < 1e-5, "dx {a} vs {b}");
    }

    // f64 reference on the same tree for the guide.
    let xf: Vec<f64> = x_host.iter().map(|&v| v as f64).collect();
    let rf: Vec<f64> = r_host.iter().map(|&v| v as f64).collect();
    let loss = |gf: &[f64]| -> f64 {
        let d = distances_f64(gf, cg, h, w);
        forward_item(&tree, &d, &xf, c).iter().zip(&rf).map(|(a, b)| a * b).sum()
    };
    let gf: Vec<f64> = g_host.iter().map(|&v| v as f64).collect();
    let step = 1e-6;
    let mut max_abs = 0.0f64;
    for i in 0..gf.len() {
        let (mut p, mut m) = (gf.clone(), gf.clone());
        p[i] += step;
        m[i] -= step;
        let fd = (loss(&p) - loss(&m)) / (2.0 * step);
        max_abs = max_abs.max(fd.abs());
        assert!((fd - gg[i] as f64).abs() < 1e-4 * (1.0 + fd.abs()), "dg[{i}]: fd {fd} vs {}", gg[i]);
    }
    assert!(max_abs > 1e-3, "guide gradient vanished; the test would prove nothing");
}

/// The student's cascade: low tree from the pillar map, second tree from the teacher, edge
/// distances from the student's own features. Gradients reach the student's features both as
/// the filtered input and through the second filter's distances, and never the tree's owner.
#[test]
fn cascade_with_borrowed_tree_differentiates_the_student() {
    let mut rng = XorShift::new(4);
    let (b, c, h, w) = (2, 3, 5, 4);
    let device = Device::flex().autodiff();
    let low = tensor4(&random(b * 2 * h * w, &mut rng, 1.0), [b, 2, h, w], &device);
    let teacher = tensor4(&random(b * c * h * w, &mut rng, 1.0), [b, c, h, w], &device).require_grad();
    let student = tensor4(&random(b * c * h * w, &mut rng, 1.0), [b, c, h, w], &device).require_grad();

    let low_guide = FilterGuide::from_features(low, 1.0).unwrap();
    let teacher_guide = FilterGuide::from_features(teacher.clone().detach(), 1.0).unwrap();
    let student_guide = FilterGuide::with_tree_of(&teacher_guide, student.clone(), 1.0).unwrap();
    let m = affinity(student.clone(), &low_guide, &student_guide).unwrap();
    assert_eq!(m.dims(), [b, c, h, w]);
    let grads = m.powi_scalar(2).sum().backward();
    let gs = values(student.grad(&grads).unwrap());
    assert!(gs.iter().any(|v| v.abs() > 1e-6));
    assert!(teacher.grad(&grads).is_none());

    // The convenience form equals the explicit cascade (trees and distances from each guide).
    let plain = Device::flex();
    let (s, l) = (student.clone().inner(), low_guide.edge_dist.clone().inner());
    let low_map = tensor4(&random(b * 2 * h * w, &mut rng, 1.0), [b, 2, h, w], &plain);
    let got = values(affinity_from_guides(s.clone(), low_map.clone(), s.clone()).unwrap());
    let lg = FilterGuide::from_features(low_map, 1.0).unwrap();
    let hg = FilterGuide::from_features(s.clone(), 1.0).unwrap();
    let want = values(hg.filter(lg.filter(s).unwrap()).unwrap());
    assert_eq!(got, want);
    assert_eq!(l.dims()[0], b);
}
