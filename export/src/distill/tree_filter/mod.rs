//! The learnable tree filter (Song et al. 2019, in its TreeEnergyLoss form) over BEV maps.
//!
//! A guidance map defines a 4-connected grid graph whose edge weights are the squared L2
//! distances between the guidance vectors of neighbouring cells ([`grid_edge_distances`]).
//! Its minimum spanning tree ([`mst`], Borůvka, per batch item) in breadth-first order
//! ([`bfs`]) is the filter's support; filtering ([`filter`], wrapped as a Burn operation in
//! [`op`]) spreads every cell's features over the whole tree with weights that decay as
//! `exp(-distance)` along tree paths. The tree is a constant; the filtering is differentiable
//! with respect to the features and to the edge distances.
//!
//! The feature-distillation cascade ([`affinity`]) filters twice: along the tree of the
//! low-level guide (the raw pillar BEV map), then along the tree of the high-level guide.

pub mod bfs;
#[cfg(any(feature = "wgpu", feature = "cuda", feature = "rocm"))]
pub mod cube;
pub mod filter;
pub mod mst;
pub mod op;

use burn::backend::Dispatch;
use burn::tensor::Tensor;
use lidar2map::{Error, Result};
use rayon::prelude::*;

pub use bfs::BfsTree;
pub use mst::{minimum_spanning_tree, GridGraph};
pub use op::{TreeFilterBackend, TreeSet};

/// Squared L2 distances between the guidance vectors of every pair of grid neighbours.
///
/// # Shapes
/// - `guide`: `[B, C, H, W]`
/// - output: `[B, E]` with `E = H (W - 1) + (H - 1) W`, edges in the canonical order of
///   [`GridGraph`] (horizontal edges row by row, then vertical edges)
///
/// Differentiable with respect to `guide`. Fails when the map has fewer than 2 cells.
pub fn grid_edge_distances(guide: Tensor<4>) -> Result<Tensor<2>> {
    let [b, c, h, w] = guide.dims();
    if h * w < 2 {
        return Err(Error::InvalidArgument(format!(
            "tree filter guide: expected a map of at least 2 cells, found {h} x {w}"
        )));
    }
    let mut parts = Vec::with_capacity(2);
    if w > 1 {
        let diff =
            guide.clone().slice([0..b, 0..c, 0..h, 1..w]) - guide.clone().slice([0..b, 0..c, 0..h, 0..w - 1]);
        parts.push((diff.clone() * diff).sum_dim(1).reshape([b, h * (w - 1)]));
    }
    if h > 1 {
        let diff = guide.clone().slice([0..b, 0..c, 1..h, 0..w]) - guide.slice([0..b, 0..c, 0..h - 1, 0..w]);
        parts.push((diff.clone() * diff).sum_dim(1).reshape([b, (h - 1) * w]));
    }
    Ok(if parts.len() == 1 { parts.remove(0) } else { Tensor::cat(parts, 1) })
}

/// The breadth-first minimum spanning tree of every batch item's grid graph (Borůvka, in
/// parallel over the batch). Reads the distances' values; no gradient flows through the tree.
///
/// # Shapes
/// - `edge_dist`: `[B, E]` for a `rows x cols` grid (see [`grid_edge_distances`])
pub fn build_trees(edge_dist: &Tensor<2>, rows: usize, cols: usize) -> Result<TreeSet> {
    let graph = GridGraph::new(rows, cols);
    let [b, e] = edge_dist.dims();
    if e != graph.num_edges() {
        return Err(Error::InvalidArgument(format!(
            "tree filter edge distances: expected {} edges for a {rows} x {cols} grid, found {e}",
            graph.num_edges()
        )));
    }
    let values = edge_dist.clone().into_data().try_into_vec_as::<f32>().map_err(|err| {
        Error::Internal(format!("tree filter: edge distances not readable as f32: {err:?}"))
    })?;
    let trees: Vec<BfsTree> = values
        .par_chunks(e.max(1))
        .take(b)
        .map(|d| BfsTree::new(graph, &minimum_spanning_tree(graph, d)))
        .collect();
    Ok(TreeSet::new(trees))
}

/// Filters `features` along `trees` with edge factors `exp(-edge_dist)`, normalised by the same
/// filtering of a map of ones: `out[i] = Σ_j S(i,j) x[j] / Σ_j S(i,j)`.
///
/// Differentiable with respect to `features` and `edge_dist` (on an autodiff device).
///
/// # Shapes
/// - `features`: `[B, C, H, W]`
/// - `edge_dist`: `[B, E]`, canonical grid-edge order for `H x W`
/// - output: `[B, C, H, W]`
pub fn tree_filter(features: Tensor<4>, edge_dist: Tensor<2>, trees: &TreeSet) -> Result<Tensor<4>> {
    let [b, c, h, w] = features.dims();
    let graph = GridGraph::new(h, w);
    let [db, de] = edge_dist.dims();
    if db != b || de != graph.num_edges() {
        return Err(Error::InvalidArgument(format!(
            "tree filter edge distances: expected [{b}, {}], found [{db}, {de}]",
            graph.num_edges()
        )));
    }
    if trees.len() != b {
        return Err(Error::InvalidArgument(format!(
            "tree filter: expected {b} trees (one per batch item), found {}",
            trees.len()
        )));
    }
    if let Some(t) = trees.trees().iter().find(|t| t.num_nodes != h * w) {
        return Err(Error::InvalidArgument(format!(
            "tree filter: tree spans {} cells, features have {h} x {w} = {}",
            t.num_nodes,
            h * w
        )));
    }
    let x = features.reshape([b, c, h * w]);
    let out = <Dispatch as TreeFilterBackend>::tree_filter(
        x.into_dispatch(),
        edge_dist.into_dispatch(),
        trees.clone(),
    );
    Ok(Tensor::<3>::from_dispatch(out).reshape([b, c, h, w]))
}

/// One stage of the filter cascade: a spanning tree per batch item and the edge distances that
/// give the filter's edge factors.
#[derive(Clone, Debug)]
pub struct FilterGuide {
    /// The spanning trees (constants).
    pub trees: TreeSet,
    /// `[B, E]` edge distances (may carry gradients).
    pub edge_dist: Tensor<2>,
}

impl FilterGuide {
    /// Tree and distances from the same guidance map: distances `distance_scale * |g_i - g_j|²`.
    ///
    /// # Shapes
    /// - `guide`: `[B, C, H, W]`
    pub fn from_features(guide: Tensor<4>, distance_scale: f32) -> Result<Self> {
        let [_, _, h, w] = guide.dims();
        let edge_dist = grid_edge_distances(guide)? * distance_scale;
        let trees = build_trees(&edge_dist, h, w)?;
        Ok(Self { trees, edge_dist })
    }

    /// The tree of `tree_of` with distances from another guidance map (the student's second
    /// filter: the teacher's tree, the student's own feature distances).
    ///
    /// # Shapes
    /// - `guide`: `[B, C, H, W]`, the same `B, H, W` as `tree_of`'s map
    pub fn with_tree_of(tree_of: &FilterGuide, guide: Tensor<4>, distance_scale: f32) -> Result<Self> {
        let edge_dist = grid_edge_distances(guide)? * distance_scale;
        if edge_dist.dims() != tree_of.edge_dist.dims() {
            return Err(Error::InvalidArgument(format!(
                "tree filter guide: edge distances {:?} do not match the tree's grid {:?}",
                edge_dist.dims(),
                tree_of.edge_dist.dims()
            )));
        }
        Ok(Self { trees: tree_of.trees.clone(), edge_dist })
    }

    /// Filters `features` along this guide's tree.
    ///
    /// # Shapes
    /// - `features`: `[B, C, H, W]` → `[B, C, H, W]`
    pub fn filter(&self, features: Tensor<4>) -> Result<Tensor<4>> {
        tree_filter(features, self.edge_dist.clone(), &self.trees)
    }
}

/// The affinity map of the feature distillation: `TF(TF(F, low), high)`.
///
/// # Shapes
/// - `features`: `[B, C, H, W]`; both guides built on `H x W` maps of batch `B`
/// - output: `[B, C, H, W]`
pub fn affinity(features: Tensor<4>, low: &FilterGuide, high: &FilterGuide) -> Result<Tensor<4>> {
    high.filter(low.filter(features)?)
}

/// Convenience form of [`affinity`] with both guides given as maps (trees and distances from
/// each, unit distance scale).
///
/// # Shapes
/// - `features`: `[B, C, H, W]`, `low_guide`: `[B, C_low, H, W]`, `high_guide`: `[B, C_high, H, W]`
/// - output: `[B, C, H, W]`
pub fn affinity_from_guides(
    features: Tensor<4>,
    low_guide: Tensor<4>,
    high_guide: Tensor<4>,
) -> Result<Tensor<4>> {
    let low = FilterGuide::from_features(low_guide, 1.0)?;
    let high = FilterGuide::from_features(high_guide, 1.0)?;
    affinity(features, &low, &high)
}

#[cfg(test)]
pub(crate) mod test_rng {
    /// A small deterministic generator (xorshift) so the tests need no extra crate.
    #[derive(Debug)]
    pub(crate) struct XorShift(u64);

    impl XorShift {
        pub(crate) fn new(seed: u64) -> Self {
            Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }

        /// Uniform in [0, 1).
        pub(crate) fn next_f32(&mut self) -> f32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 40) as f32 / (1u64 << 24) as f32
        }
    }
}

#[cfg(test)]
mod tests;
