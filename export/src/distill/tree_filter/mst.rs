//! The 4-connected grid graph over a BEV map and its minimum spanning tree (Borůvka).
//!
//! Cells are numbered row-major, `node = row * cols + col`. Edges have a fixed canonical order:
//! first the horizontal edges `(r, c) – (r, c + 1)` row by row (`r * (cols - 1) + c`), then the
//! vertical edges `(r, c) – (r + 1, c)` (`rows * (cols - 1) + r * cols + c`). Edge weights are
//! always given in this order, so a tensor of shape `[B, edges]` lines up with [`GridGraph::edge`].

/// The 4-connected graph of a `rows x cols` grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridGraph {
    /// Number of rows (the y axis of a BEV map).
    pub rows: usize,
    /// Number of columns (the x axis of a BEV map).
    pub cols: usize,
}

impl GridGraph {
    /// The graph of a `rows x cols` grid.
    pub fn new(rows: usize, cols: usize) -> Self {
        Self { rows, cols }
    }

    /// Number of nodes (cells).
    pub fn num_nodes(&self) -> usize {
        self.rows * self.cols
    }

    /// Number of horizontal edges, `rows * (cols - 1)`.
    pub fn num_horizontal_edges(&self) -> usize {
        self.rows * self.cols.saturating_sub(1)
    }

    /// Number of edges, `rows * (cols - 1) + (rows - 1) * cols`.
    pub fn num_edges(&self) -> usize {
        self.num_horizontal_edges() + self.rows.saturating_sub(1) * self.cols
    }

    /// The two end nodes of edge `e` (canonical order), the smaller node first.
    /// `e` must be below [`num_edges`](Self::num_edges).
    #[inline]
    pub fn edge(&self, e: usize) -> (usize, usize) {
        let nh = self.num_horizontal_edges();
        if e < nh {
            let w = self.cols - 1;
            let (r, c) = (e / w, e % w);
            let a = r * self.cols + c;
            (a, a + 1)
        } else {
            let a = e - nh;
            (a, a + self.cols)
        }
    }
}

/// Disjoint sets with path halving and union by size.
#[derive(Debug)]
struct DisjointSets {
    parent: Vec<u32>,
    size: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        Self { parent: (0..n as u32).collect(), size: vec![1; n] }
    }

    #[inline]
    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let grand = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = grand;
            x = grand;
        }
        x
    }

    /// Joins the sets of `a` and `b`; false when they were already one set.
    #[inline]
    fn union(&mut self, a: u32, b: u32) -> bool {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        if self.size[ra as usize] < self.size[rb as usize] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb as usize] = ra;
        self.size[ra as usize] += self.size[rb as usize];
        true
    }
}

/// True when edge `a` (weight `wa`) is lighter than edge `b` (weight `wb`). Ties are broken by
/// the edge index so that every edge has a distinct rank, which makes Borůvka's picks consistent
/// (no cycles) and the tree unique. NaN sorts after every number (`total_cmp`).
#[inline]
fn lighter(wa: f32, a: usize, wb: f32, b: usize) -> bool {
    match wa.total_cmp(&wb) {
        std::cmp::Ordering::Less => true,
        std::cmp::Ordering::Greater => false,
        std::cmp::Ordering::Equal => a < b,
    }
}

/// The minimum spanning tree of the grid graph under `weights` (one per edge, canonical order),
/// by Borůvka's algorithm: every round, each component picks its lightest outgoing edge and all
/// picks are merged. Returns the tree's edge indices, sorted ascending (`num_nodes - 1` of them
/// for a non-empty grid).
///
/// `weights.len()` must equal `graph.num_edges()`; extra weights are ignored and missing ones
/// make the corresponding edges unusable (the result is then a spanning forest).
pub fn minimum_spanning_tree(graph: GridGraph, weights: &[f32]) -> Vec<u32> {
    let n = graph.num_nodes();
    let m = graph.num_edges().min(weights.len());
    let mut sets = DisjointSets::new(n);
    let mut tree: Vec<u32> = Vec::with_capacity(n.saturating_sub(1));
    // Cheapest outgoing edge per component root, `u32::MAX` when none yet.
    let mut cheapest = vec![u32::MAX; n];
    let mut components = n;
    while components > 1 {
        cheapest.iter_mut().for_each(|c| *c = u32::MAX);
        for (e, &w) in weights.iter().enumerate().take(m) {
            let (a, b) = graph.edge(e);
            let (ra, rb) = (sets.find(a as u32), sets.find(b as u32));
            if ra == rb {
                continue;
            }
            for r in [ra, rb] {
                let best = cheapest[r as usize];
                if best == u32::MAX || lighter(w, e, weights[best as usize], best as usize) {
                    cheapest[r as usize] = e as u32;
                }
            }
        }
        let mut merged = false;
        for &e in &cheapest {
            if e == u32::MAX {
                continue;
            }
            let (a, b) = graph.edge(e as usize);
            if sets.union(a as u32, b as u32) {
                tree.push(e);
                components -= 1;
                merged = true;
            }
        }
        if !merged {
            break;
        }
    }
    tree.sort_unstable();
    tree
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distill::tree_filter::test_rng::XorShift;

    /// Kruskal by brute force: sort all edges, add each that joins two components (found by a
    /// plain label array relabelled on every merge — no union-find shared with Borůvka).
    fn kruskal(graph: GridGraph, weights: &[f32]) -> Vec<u32> {
        let mut order: Vec<usize> = (0..graph.num_edges()).collect();
        order.sort_by(|&a, &b| weights[a].total_cmp(&weights[b]).then(a.cmp(&b)));
        let mut label: Vec<usize> = (0..graph.num_nodes()).collect();
        let mut tree = Vec::new();
        for e in order {
            let (a, b) = graph.edge(e);
            let (la, lb) = (label[a], label[b]);
            if la != lb {
                label.iter_mut().filter(|l| **l == lb).for_each(|l| *l = la);
                tree.push(e as u32);
            }
        }
        tree.sort_unstable();
        tree
    }

    fn total(weights: &[f32], tree: &[u32]) -> f64 {
        tree.iter().map(|&e| weights[e as usize] as f64).sum()
    }

    #[test]
    fn edges_are_the_grid_neighbours() {
        let g = GridGraph::new(3, 4);
        assert_eq!(g.num_edges(), 3 * 3 + 2 * 4);
        assert_eq!(g.edge(0), (0, 1));
        assert_eq!(g.edge(3), (4, 5));
        assert_eq!(g.edge(9), (0, 4));
        assert_eq!(g.edge(16), (7, 11));
        for e in 0..g.num_edges() {
            let (a, b) = g.edge(e);
            let (ra, ca, rb, cb) = (a / 4, a % 4, b / 4, b % 4);
            assert_eq!(ra.abs_diff(rb) + ca.abs_diff(cb), 1, "edge {e} joins non-neighbours");
        }
    }

    #[test]
    fn boruvka_equals_kruskal_on_random_grids() {
        let mut rng = XorShift::new(7);
        for (rows, cols) in [(1, 1), (1, 6), (5, 1), (2, 2), (4, 5), (7, 3), (9, 11), (16, 16)] {
            for trial in 0..5 {
                let g = GridGraph::new(rows, cols);
                let weights: Vec<f32> = (0..g.num_edges()).map(|_| rng.next_f32()).collect();
                let b = minimum_spanning_tree(g, &weights);
                let k = kruskal(g, &weights);
                assert_eq!(b.len(), g.num_nodes() - 1, "{rows}x{cols} trial {trial}");
                // Distinct random weights: the MST is unique, so the edge sets are identical.
                assert_eq!(b, k, "{rows}x{cols} trial {trial}");
                assert!((total(&weights, &b) - total(&weights, &k)).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn boruvka_matches_kruskal_weight_with_ties() {
        let mut rng = XorShift::new(11);
        for trial in 0..10 {
            let g = GridGraph::new(6, 7);
            // Weights from {0, 1, 2}: many ties, several minimum trees of equal weight.
            let weights: Vec<f32> = (0..g.num_edges()).map(|_| (rng.next_f32() * 3.0).floor()).collect();
            let b = minimum_spanning_tree(g, &weights);
            let k = kruskal(g, &weights);
            assert_eq!(b.len(), g.num_nodes() - 1, "trial {trial}");
            assert_eq!(total(&weights, &b), total(&weights, &k), "trial {trial}");
            // With the index tie-break both pick the same tree.
            assert_eq!(b, k, "trial {trial}");
        }
    }
}
