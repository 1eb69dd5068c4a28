//! Breadth-first ordering of a spanning tree: the schedule of the two filtering passes.

use super::mst::GridGraph;

/// A spanning tree of a grid graph in breadth-first order from a root.
///
/// Position `k` of every array is the `k`-th node visited; a node's parent always comes at a
/// smaller position, so a reverse sweep visits leaves before their parents (leaf → root) and a
/// forward sweep visits parents before their children (root → leaf).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BfsTree {
    /// Number of nodes (cells).
    pub num_nodes: usize,
    /// `order[k]`: the node (row-major cell index) at position `k`.
    pub order: Vec<u32>,
    /// `parent_pos[k]`: the position of the parent of the node at position `k`; a root points
    /// at itself.
    pub parent_pos: Vec<u32>,
    /// `parent_edge[k]`: the canonical grid-edge index joining position `k` to its parent;
    /// `u32::MAX` for a root.
    pub parent_edge: Vec<u32>,
}

impl BfsTree {
    /// Orders the tree given by `tree_edges` (canonical grid-edge indices) breadth-first from
    /// node 0. If the edges do not span the grid (a forest), every further component is
    /// ordered from its smallest node as an additional root.
    pub fn new(graph: GridGraph, tree_edges: &[u32]) -> Self {
        let n = graph.num_nodes();
        // Adjacency in compressed rows: degree count, prefix sums, fill.
        let mut start = vec![0u32; n + 1];
        for &e in tree_edges {
            let (a, b) = graph.edge(e as usize);
            start[a + 1] += 1;
            start[b + 1] += 1;
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut adj = vec![(0u32, 0u32); 2 * tree_edges.len()];
        for &e in tree_edges {
            let (a, b) = graph.edge(e as usize);
            adj[fill[a] as usize] = (b as u32, e);
            fill[a] += 1;
            adj[fill[b] as usize] = (a as u32, e);
            fill[b] += 1;
        }

        let mut pos_of = vec![u32::MAX; n];
        let mut order = Vec::with_capacity(n);
        let mut parent_pos = Vec::with_capacity(n);
        let mut parent_edge = Vec::with_capacity(n);
        for root in 0..n {
            if pos_of[root] != u32::MAX {
                continue;
            }
            let root_pos = order.len() as u32;
            pos_of[root] = root_pos;
            order.push(root as u32);
            parent_pos.push(root_pos);
            parent_edge.push(u32::MAX);
            let mut head = root_pos as usize;
            while head < order.len() {
                let node = order[head] as usize;
                for &(next, e) in &adj[start[node] as usize..start[node + 1] as usize] {
                    if pos_of[next as usize] == u32::MAX {
                        pos_of[next as usize] = order.len() as u32;
                        order.push(next);
                        parent_pos.push(head as u32);
                        parent_edge.push(e);
                    }
                }
                head += 1;
            }
        }
        Self { num_nodes: n, order, parent_pos, parent_edge }
    }

    /// True when position `k` holds a root (no parent edge).
    #[inline]
    pub fn is_root(&self, k: usize) -> bool {
        self.parent_edge[k] == u32::MAX
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::distill::tree_filter::mst::minimum_spanning_tree;
    use crate::distill::tree_filter::test_rng::XorShift;

    #[test]
    fn bfs_visits_every_node_once_with_parents_first() {
        let mut rng = XorShift::new(3);
        let g = GridGraph::new(6, 9);
        let w: Vec<f32> = (0..g.num_edges()).map(|_| rng.next_f32()).collect();
        let edges = minimum_spanning_tree(g, &w);
        let t = BfsTree::new(g, &edges);
        let mut seen = vec![false; g.num_nodes()];
        for &v in &t.order {
            assert!(!seen[v as usize]);
            seen[v as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
        assert_eq!(t.order[0], 0);
        assert!(t.is_root(0));
        let mut used: Vec<u32> = Vec::new();
        for k in 1..t.num_nodes {
            assert!(!t.is_root(k));
            let p = t.parent_pos[k] as usize;
            assert!(p < k, "parent after child at {k}");
            let (a, b) = g.edge(t.parent_edge[k] as usize);
            let (u, v) = (t.order[k] as usize, t.order[p] as usize);
            assert!((a, b) == (u.min(v), u.max(v)), "parent edge does not join child and parent");
            used.push(t.parent_edge[k]);
        }
        used.sort_unstable();
        assert_eq!(used, edges);
    }

    #[test]
    fn forest_gets_one_root_per_component() {
        let g = GridGraph::new(2, 3);
        // Edges (0,1) and (4,5) only: components {0,1}, {2}, {3}, {4,5}.
        let t = BfsTree::new(g, &[0, 3]);
        let roots = (0..t.num_nodes).filter(|&k| t.is_root(k)).count();
        assert_eq!(roots, 4);
        assert_eq!(t.order.len(), 6);
    }
}
