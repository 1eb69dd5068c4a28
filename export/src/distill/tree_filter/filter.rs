//! The tree filter's forward and backward passes, by hand, on CPU.
//!
//! For a spanning tree with an edge factor `w_e = exp(-d_e)` on every edge, the similarity of
//! two cells is `S(i, j)` = the product of the factors along the tree path between them
//! (`S(i, i) = 1`). The filter is
//!
//! ```text
//! out_c[i] = Σ_j S(i, j) x_c[j] / Σ_j S(i, j)
//! ```
//!
//! computed in linear time by two sweeps over the breadth-first order:
//! leaf → root `A[i] = x[i] + Σ_{child k} w_k A[k]` (the subtree sums), then root → leaf
//! `Y[root] = A[root]`, `Y[i] = w_i Y[parent] + (1 - w_i²) A[i]` (the whole-tree sums).
//! The denominator `Z = Y` of the same sweeps on a map of ones is shared by all channels.
//!
//! The backward pass runs the two sweeps' adjoints in the opposite order. Gradients flow to
//! the input features and to the edge distances `d` (through `w = exp(-d)`), for both the
//! numerator and the denominator `Z`. The tree itself is a constant.
//!
//! Layouts: features `[C, N]` per batch item with `N = rows * cols` (row-major cells), edge
//! distances `[E]` per batch item in the canonical grid-edge order of
//! [`GridGraph`](super::mst::GridGraph). Batch items run in parallel, and so do the channels
//! inside each item (rayon), in fixed groups whose sums are added in order: a pass gives the
//! same bits on every run, however the threads are scheduled.

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub};

use rayon::prelude::*;

use super::bfs::BfsTree;

/// The floating-point types the filter runs in: `f32` for training, `f64` for exact tests.
pub trait Real:
    Copy
    + Send
    + Sync
    + Default
    + PartialOrd
    + std::fmt::Debug
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
{
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
    /// `e^self`.
    fn exp(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn exp(self) -> Self {
        f32::exp(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn exp(self) -> Self {
        f64::exp(self)
    }
}

/// The edge factor `exp(-d)` of each position's parent edge (position order; roots get 0).
pub fn edge_factors<T: Real>(tree: &BfsTree, edge_dist: &[T]) -> Vec<T> {
    tree.parent_edge
        .iter()
        .map(|&e| if e == u32::MAX { T::ZERO } else { (-edge_dist[e as usize]).exp() })
        .collect()
}

/// Leaf → root sweep: `a` (position order, already holding the inputs) becomes the subtree sums.
#[inline]
fn sweep_up<T: Real>(tree: &BfsTree, w: &[T], a: &mut [T]) {
    for k in (0..tree.num_nodes).rev() {
        if !tree.is_root(k) {
            let p = tree.parent_pos[k] as usize;
            let v = w[k] * a[k];
            a[p] += v;
        }
    }
}

/// Root → leaf sweep: `y` (position order) becomes the whole-tree sums from the subtree sums `a`.
#[inline]
fn sweep_down<T: Real>(tree: &BfsTree, w: &[T], a: &[T], y: &mut [T]) {
    for k in 0..tree.num_nodes {
        y[k] = if tree.is_root(k) {
            a[k]
        } else {
            let p = tree.parent_pos[k] as usize;
            w[k] * y[p] + (T::ONE - w[k] * w[k]) * a[k]
        };
    }
}

/// Both sweeps on one channel given in node order; `a` and `y` come back in position order.
fn two_pass<T: Real>(tree: &BfsTree, w: &[T], x_node: &[T], a: &mut [T], y: &mut [T]) {
    for (k, &v) in tree.order.iter().enumerate() {
        a[k] = x_node[v as usize];
    }
    sweep_up(tree, w, a);
    sweep_down(tree, w, a, y);
}

/// Adjoint of both sweeps. On entry `gy` holds dL/dY (position order); it is consumed.
/// Adds dL/dw into `gw` and leaves dL/dx (position order) in `ga`.
fn two_pass_adjoint<T: Real>(
    tree: &BfsTree,
    w: &[T],
    a: &[T],
    y: &[T],
    gy: &mut [T],
    ga: &mut [T],
    gw: &mut [T],
) {
    // Adjoint of the root → leaf sweep, leaves first: a node's gy is complete once all of its
    // children (later positions) have passed theirs up.
    for k in (0..tree.num_nodes).rev() {
        if tree.is_root(k) {
            ga[k] = gy[k];
        } else {
            let p = tree.parent_pos[k] as usize;
            let g = gy[k];
            gw[k] += g * (y[p] - (w[k] + w[k]) * a[k]);
            ga[k] = (T::ONE - w[k] * w[k]) * g;
            gy[p] += w[k] * g;
        }
    }
    // Adjoint of the leaf → root sweep, root first: a parent's ga is final before its children.
    for k in 0..tree.num_nodes {
        if !tree.is_root(k) {
            let p = tree.parent_pos[k] as usize;
            let gp = ga[p];
            gw[k] += gp * a[k];
            ga[k] += w[k] * gp;
        }
    }
}

/// The normaliser: subtree sums `a1` and whole-tree sums `z` of a map of ones (position order).
fn ones_pass<T: Real>(tree: &BfsTree, w: &[T]) -> (Vec<T>, Vec<T>) {
    let n = tree.num_nodes;
    let mut a1 = vec![T::ONE; n];
    let mut z = vec![T::ZERO; n];
    sweep_up(tree, w, &mut a1);
    sweep_down(tree, w, &a1, &mut z);
    (a1, z)
}

/// Channels per parallel task of the backward pass (fixed, so that its sums are reproducible).
const CHANNEL_GROUP: usize = 8;

/// Forward pass for one batch item: `x` is `[channels, N]` (node order), `edge_dist` is `[E]`.
/// Returns the filtered `[channels, N]`.
pub fn forward_item<T: Real>(tree: &BfsTree, edge_dist: &[T], x: &[T], channels: usize) -> Vec<T> {
    let n = tree.num_nodes;
    let w = edge_factors(tree, edge_dist);
    let (_, z) = ones_pass(tree, &w);
    let mut out = vec![T::ZERO; channels * n];
    out.par_chunks_mut(n.max(1)).zip(x.par_chunks(n.max(1))).for_each_init(
        || (vec![T::ZERO; n], vec![T::ZERO; n]),
        |(a, y), (out_c, x_c)| {
            two_pass(tree, &w, x_c, a, y);
            for (k, &v) in tree.order.iter().enumerate() {
                out_c[v as usize] = y[k] / z[k];
            }
        },
    );
    out
}

/// Backward pass for one batch item: given dL/d(out) `grad_out` (`[channels, N]`, node order),
/// returns (dL/dx `[channels, N]`, dL/d(edge_dist) `[E]` with `E = edge_dist.len()`; edges off
/// the tree get 0).
pub fn backward_item<T: Real>(
    tree: &BfsTree,
    edge_dist: &[T],
    x: &[T],
    grad_out: &[T],
    channels: usize,
) -> (Vec<T>, Vec<T>) {
    let n = tree.num_nodes;
    let w = edge_factors(tree, edge_dist);
    let (a1, z) = ones_pass(tree, &w);
    let mut gx = vec![T::ZERO; channels * n];
    let chunk = n.max(1);

    // Per channel: the numerator's adjoint; accumulate dL/dw and dL/dZ over channels.
    struct Acc<T> {
        gw: Vec<T>,
        gz: Vec<T>,
        a: Vec<T>,
        y: Vec<T>,
        gy: Vec<T>,
        ga: Vec<T>,
    }
    let new_acc = || Acc {
        gw: vec![T::ZERO; n],
        gz: vec![T::ZERO; n],
        a: vec![T::ZERO; n],
        y: vec![T::ZERO; n],
        gy: vec![T::ZERO; n],
        ga: vec![T::ZERO; n],
    };
    // Channels are taken in fixed groups, each summed in channel order, and the groups' sums
    // are added in group order: the result does not depend on how rayon schedules the work
    // (a fold/reduce over work-stolen splits rounds differently run to run).
    let groups: Vec<(Vec<T>, Vec<T>)> = gx
        .par_chunks_mut(chunk * CHANNEL_GROUP)
        .zip(x.par_chunks(chunk * CHANNEL_GROUP))
        .zip(grad_out.par_chunks(chunk * CHANNEL_GROUP))
        .map(|((gx_g, x_g), g_g)| {
            let mut acc = new_acc();
            for ((gx_c, x_c), g_c) in gx_g.chunks_mut(chunk).zip(x_g.chunks(chunk)).zip(g_g.chunks(chunk)) {
                let Acc { gw, gz, a, y, gy, ga } = &mut acc;
                two_pass(tree, &w, x_c, a, y);
                // out = Y / Z: dY = g / Z, dZ = -g Y / Z².
                for (k, &v) in tree.order.iter().enumerate() {
                    let g = g_c[v as usize];
                    gy[k] = g / z[k];
                    gz[k] += -(g * y[k]) / (z[k] * z[k]);
                }
                two_pass_adjoint(tree, &w, a, y, gy, ga, gw);
                for (k, &v) in tree.order.iter().enumerate() {
                    gx_c[v as usize] = ga[k];
                }
            }
            (acc.gw, acc.gz)
        })
        .collect();
    let (mut gw, mut gz) = (vec![T::ZERO; n], vec![T::ZERO; n]);
    for (gw_g, gz_g) in groups {
        gw.iter_mut().zip(gw_g).for_each(|(s, v)| *s += v);
        gz.iter_mut().zip(gz_g).for_each(|(s, v)| *s += v);
    }

    // The denominator's adjoint: the same sweeps on the ones map, with dL/dZ as the seed.
    let mut ga = vec![T::ZERO; n];
    two_pass_adjoint(tree, &w, &a1, &z, &mut gz, &mut ga, &mut gw);

    // w = exp(-d): dL/dd = -w dL/dw.
    let mut gd = vec![T::ZERO; edge_dist.len()];
    for k in 0..n {
        let e = tree.parent_edge[k];
        if e != u32::MAX {
            gd[e as usize] = -(w[k] * gw[k]);
        }
    }
    (gx, gd)
}

/// Forward pass over a batch: `x` is `[B, channels, N]`, `edge_dist` is `[B, E]`, one tree per
/// batch item. Returns `[B, channels, N]`.
pub fn forward_batch<T: Real>(trees: &[BfsTree], edge_dist: &[T], x: &[T], channels: usize) -> Vec<T> {
    let b = trees.len().max(1);
    let (item_x, item_e) = (x.len() / b, edge_dist.len() / b);
    let parts: Vec<Vec<T>> = trees
        .par_iter()
        .enumerate()
        .map(|(i, tree)| {
            forward_item(
                tree,
                &edge_dist[i * item_e..(i + 1) * item_e],
                &x[i * item_x..(i + 1) * item_x],
                channels,
            )
        })
        .collect();
    parts.concat()
}

/// Backward pass over a batch: returns (dL/dx `[B, channels, N]`, dL/d(edge_dist) `[B, E]`).
pub fn backward_batch<T: Real>(
    trees: &[BfsTree],
    edge_dist: &[T],
    x: &[T],
    grad_out: &[T],
    channels: usize,
) -> (Vec<T>, Vec<T>) {
    let b = trees.len().max(1);
    let (item_x, item_e) = (x.len() / b, edge_dist.len() / b);
    let parts: Vec<(Vec<T>, Vec<T>)> = trees
        .par_iter()
        .enumerate()
        .map(|(i, tree)| {
            backward_item(
                tree,
                &edge_dist[i * item_e..(i + 1) * item_e],
                &x[i * item_x..(i + 1) * item_x],
                &grad_out[i * item_x..(i + 1) * item_x],
                channels,
            )
        })
        .collect();
    let mut gx = Vec::with_capacity(x.len());
    let mut gd = Vec::with_capacity(edge_dist.len());
    for (a, d) in parts {
        gx.extend(a);
        gd.extend(d);
    }
    (gx, gd)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distill::tree_filter::mst::{minimum_spanning_tree, GridGraph};
    use crate::distill::tree_filter::test_rng::XorShift;

    fn random_tree(g: GridGraph, rng: &mut XorShift) -> BfsTree {
        let w: Vec<f32> = (0..g.num_edges()).map(|_| rng.next_f32()).collect();
        BfsTree::new(g, &minimum_spanning_tree(g, &w))
    }

    /// S(i, j) by walking the tree path explicitly: climb from both ends to the common ancestor.
    fn path_similarity(tree: &BfsTree, w: &[f64], i: usize, j: usize) -> f64 {
        let mut pos_of = vec![0usize; tree.num_nodes];
        for (k, &v) in tree.order.iter().enumerate() {
            pos_of[v as usize] = k;
        }
        let depth = |mut k: usize| {
            let mut d = 0;
            while !tree.is_root(k) {
                k = tree.parent_pos[k] as usize;
                d += 1;
            }
            d
        };
        let (mut a, mut b) = (pos_of[i], pos_of[j]);
        let (mut da, mut db) = (depth(a), depth(b));
        let mut s = 1.0;
        while da > db {
            s *= w[a];
            a = tree.parent_pos[a] as usize;
            da -= 1;
        }
        while db > da {
            s *= w[b];
            b = tree.parent_pos[b] as usize;
            db -= 1;
        }
        while a != b {
            s *= w[a] * w[b];
            a = tree.parent_pos[a] as usize;
            b = tree.parent_pos[b] as usize;
        }
        s
    }

    /// The definition: out_c[i] = Σ_j S(i,j) x_c[j] / Σ_j S(i,j), O(N²) per channel.
    fn naive(tree: &BfsTree, d: &[f64], x: &[f64], channels: usize) -> Vec<f64> {
        let n = tree.num_nodes;
        let w = edge_factors(tree, d);
        let s: Vec<f64> = (0..n * n).map(|ij| path_similarity(tree, &w, ij / n, ij % n)).collect();
        let mut out = vec![0.0; channels * n];
        for c in 0..channels {
            for i in 0..n {
                let (mut num, mut den) = (0.0, 0.0);
                for j in 0..n {
                    num += s[i * n + j] * x[c * n + j];
                    den += s[i * n + j];
                }
                out[c * n + i] = num / den;
            }
        }
        out
    }

    fn random_inputs(g: GridGraph, channels: usize, rng: &mut XorShift) -> (Vec<f64>, Vec<f64>) {
        let x: Vec<f64> = (0..channels * g.num_nodes()).map(|_| rng.next_f32() as f64 * 2.0 - 1.0).collect();
        // Distances in [0.05, 1.5): factors between 0.22 and 0.95, so long paths still matter.
        let d: Vec<f64> = (0..g.num_edges()).map(|_| 0.05 + 1.45 * rng.next_f32() as f64).collect();
        (x, d)
    }

    #[test]
    fn forward_equals_the_naive_definition() {
        let mut rng = XorShift::new(21);
        for (rows, cols, channels) in [(4, 5, 3), (1, 7, 2), (3, 3, 1), (5, 4, 4)] {
            let g = GridGraph::new(rows, cols);
            let tree = random_tree(g, &mut rng);
            let (x, d) = random_inputs(g, channels, &mut rng);
            let fast = forward_item(&tree, &d, &x, channels);
            let slow = naive(&tree, &d, &x, channels);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((a - b).abs() < 1e-12, "{rows}x{cols}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn filtering_a_constant_map_returns_it() {
        let mut rng = XorShift::new(5);
        let g = GridGraph::new(6, 8);
        let tree = random_tree(g, &mut rng);
        let (_, d) = random_inputs(g, 1, &mut rng);
        let out = forward_item(&tree, &d, &vec![2.5f64; g.num_nodes()], 1);
        assert!(out.iter().all(|v| (v - 2.5).abs() < 1e-12));
    }

    /// L = Σ r ⊙ out for a fixed random r, so dL/d(out) = r.
    fn loss(tree: &BfsTree, d: &[f64], x: &[f64], r: &[f64], channels: usize) -> f64 {
        forward_item(tree, d, x, channels).iter().zip(r).map(|(a, b)| a * b).sum()
    }

    #[test]
    fn gradients_match_central_differences() {
        let mut rng = XorShift::new(33);
        // 19 channels: three channel groups of the backward, the last one partial.
        for (rows, cols, channels) in [(4, 5, 3), (3, 6, 2), (3, 4, 19)] {
            let g = GridGraph::new(rows, cols);
            let tree = random_tree(g, &mut rng);
            let (x, d) = random_inputs(g, channels, &mut rng);
            let r: Vec<f64> = (0..x.len()).map(|_| rng.next_f32() as f64 - 0.5).collect();
            let (gx, gd) = backward_item(&tree, &d, &x, &r, channels);
            let h = 1e-6;
            for i in 0..x.len() {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += h;
                xm[i] -= h;
                let fd =
                    (loss(&tree, &d, &xp, &r, channels) - loss(&tree, &d, &xm, &r, channels)) / (2.0 * h);
                assert!((fd - gx[i]).abs() < 1e-7, "dx[{i}]: fd {fd} vs {}", gx[i]);
            }
            let mut on_tree = vec![false; d.len()];
            for &e in &tree.parent_edge {
                if e != u32::MAX {
                    on_tree[e as usize] = true;
                }
            }
            for e in 0..d.len() {
                let (mut dp, mut dm) = (d.clone(), d.clone());
                dp[e] += h;
                dm[e] -= h;
                let fd =
                    (loss(&tree, &dp, &x, &r, channels) - loss(&tree, &dm, &x, &r, channels)) / (2.0 * h);
                assert!((fd - gd[e]).abs() < 1e-7, "dd[{e}]: fd {fd} vs {}", gd[e]);
                if !on_tree[e] {
                    assert_eq!(gd[e], 0.0);
                } else {
                    assert!(gd[e] != 0.0, "tree edge {e} got no gradient");
                }
            }
        }
    }

    #[test]
    fn backward_is_the_same_on_every_run() {
        // Regression: the channel sums were a rayon fold/reduce, whose split depends on work
        // stealing, so two backward passes of one input differed in the last bits; through the
        // feature distillation that made a training step irreproducible run to run.
        let mut rng = XorShift::new(77);
        let g = GridGraph::new(12, 20);
        let tree = random_tree(g, &mut rng);
        let channels = 96;
        let w: Vec<f32> = (0..g.num_edges()).map(|_| 3.0 * rng.next_f32()).collect();
        let x: Vec<f32> = (0..channels * g.num_nodes()).map(|_| rng.next_f32() - 0.5).collect();
        let r: Vec<f32> = (0..x.len()).map(|_| rng.next_f32() - 0.5).collect();
        let first = backward_item(&tree, &w, &x, &r, channels);
        for run in 0..20 {
            assert!(backward_item(&tree, &w, &x, &r, channels) == first, "run {run} differs from the first");
        }
    }

    #[test]
    fn batch_runs_items_independently() {
        let mut rng = XorShift::new(8);
        let g = GridGraph::new(4, 6);
        let trees = [random_tree(g, &mut rng), random_tree(g, &mut rng)];
        let (x0, d0) = random_inputs(g, 2, &mut rng);
        let (x1, d1) = random_inputs(g, 2, &mut rng);
        let x = [x0.clone(), x1.clone()].concat();
        let d = [d0.clone(), d1.clone()].concat();
        let out = forward_batch(&trees, &d, &x, 2);
        assert_eq!(out[..x0.len()], forward_item(&trees[0], &d0, &x0, 2)[..]);
        assert_eq!(out[x0.len()..], forward_item(&trees[1], &d1, &x1, 2)[..]);
        let (gx, gd) = backward_batch(&trees, &d, &x, &x, 2);
        let (gx1, gd1) = backward_item(&trees[1], &d1, &x1, &x1, 2);
        assert_eq!(gx[x0.len()..], gx1[..]);
        assert_eq!(gd[d0.len()..], gd1[..]);
    }
}
