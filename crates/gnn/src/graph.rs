//! The fully connected directed graph over the nodes of each sample, batched, with masks.

/// Number of directed edges of a fully connected graph without self-loops over `n` nodes.
pub fn num_edges(n: usize) -> usize {
    n * n.saturating_sub(1)
}

/// `(receiver, sender)` of edge `e` in NRI order, or `None` if `e ≥ n(n − 1)` (no such
/// edge; a graph of fewer than 2 nodes has none): edges enumerate `(i, j)`, `i ≠ j`,
/// row-major; edge `(i, j)` has receiver `i` and sender `j`, and its label is `edges[i][j]`.
/// The same order as `smg_metrics::edge_endpoints`.
///
/// ```
/// assert_eq!(smg_gnn::edge_endpoints(3, 2), Some((1, 0)));
/// assert_eq!(smg_gnn::edge_endpoints(3, 6), None);
/// assert_eq!(smg_gnn::edge_endpoints(1, 0), None);
/// ```
pub fn edge_endpoints(n: usize, e: usize) -> Option<(usize, usize)> {
    (e < num_edges(n)).then(|| endpoints(n, e))
}

/// [`edge_endpoints`] for an edge known to exist (`n ≥ 2`, `e < n(n − 1)`).
pub(crate) fn endpoints(n: usize, e: usize) -> (usize, usize) {
    debug_assert!(e < num_edges(n), "edge {e} of {n} nodes");
    let i = e / (n - 1);
    let r = e % (n - 1);
    let j = if r < i { r } else { r + 1 };
    (i, j)
}

/// The batched edge index of B samples of N nodes in PyG order: `src` (sender) and `dst`
/// (receiver) are node *columns* `b·N + node`; edge column `b·E + e` follows NRI's order.
///
/// Absent nodes (mask `false`) send and receive nothing: `edge_mask` marks edges whose two
/// endpoints are present, and `present_edges` lists them for aggregations.
#[derive(Clone, Debug, PartialEq)]
pub struct EdgeIndex {
    /// Samples in the batch.
    pub batch: usize,
    /// Nodes per sample.
    pub nodes: usize,
    /// Sender node column of every edge column (`x_j`).
    pub src: Vec<usize>,
    /// Receiver node column of every edge column (`x_i`).
    pub dst: Vec<usize>,
    /// Node presence per node column.
    pub node_mask: Vec<bool>,
    /// Edge presence per edge column (both endpoints present).
    pub edge_mask: Vec<bool>,
    /// Edge columns that are present, increasing.
    pub present_edges: Vec<usize>,
    /// Receivers of `present_edges`.
    pub present_dst: Vec<usize>,
    /// Whether every node is present (aggregations can skip the mask).
    pub all_present: bool,
}

impl EdgeIndex {
    /// The edge index for `batch` samples of `nodes` nodes; `node_mask` (`[batch·nodes]`,
    /// `true` = present) defaults to all present.
    ///
    /// # Panics
    /// If `nodes < 2` or the mask has the wrong length (callers validate inputs first).
    pub fn new(batch: usize, nodes: usize, node_mask: Option<&[bool]>) -> Self {
        assert!(
            nodes >= 2,
            "smg-gnn: a graph needs at least 2 nodes, got {nodes}"
        );
        let node_mask: Vec<bool> = match node_mask {
            Some(m) => {
                assert_eq!(m.len(), batch * nodes, "smg-gnn: node mask length");
                m.to_vec()
            }
            None => vec![true; batch * nodes],
        };
        let e = num_edges(nodes);
        let mut src = Vec::with_capacity(batch * e);
        let mut dst = Vec::with_capacity(batch * e);
        let mut edge_mask = Vec::with_capacity(batch * e);
        let mut present_edges = Vec::with_capacity(batch * e);
        let mut present_dst = Vec::with_capacity(batch * e);
        for b in 0..batch {
            for k in 0..e {
                let (i, j) = endpoints(nodes, k);
                let (r, s) = (b * nodes + i, b * nodes + j);
                src.push(s);
                dst.push(r);
                let present = node_mask[r] && node_mask[s];
                edge_mask.push(present);
                if present {
                    present_edges.push(b * e + k);
                    present_dst.push(r);
                }
            }
        }
        let all_present = node_mask.iter().all(|&m| m);
        Self {
            batch,
            nodes,
            src,
            dst,
            node_mask,
            edge_mask,
            present_edges,
            present_dst,
            all_present,
        }
    }

    /// Edges per sample.
    pub fn edges_per_sample(&self) -> usize {
        num_edges(self.nodes)
    }

    /// Node columns in all.
    pub fn node_cols(&self) -> usize {
        self.batch * self.nodes
    }

    /// Edge columns in all.
    pub fn edge_cols(&self) -> usize {
        self.src.len()
    }

    /// Number of present nodes.
    pub fn present_nodes(&self) -> usize {
        self.node_mask.iter().filter(|&&m| m).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nri_edge_order() {
        // N = 3: (0,1) (0,2) (1,0) (1,2) (2,0) (2,1).
        let ends: Vec<_> = (0..6).filter_map(|e| edge_endpoints(3, e)).collect();
        assert_eq!(ends, vec![(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]);
        assert_eq!(edge_endpoints(3, 6), None);
        assert_eq!(edge_endpoints(1, 0), None);
        assert_eq!(edge_endpoints(0, 0), None);
        let g = EdgeIndex::new(2, 3, Some(&[true, true, false, true, true, true]));
        assert_eq!(g.edge_cols(), 12);
        assert_eq!(g.dst[6], 3, "second sample offsets node columns by N");
        assert_eq!(g.src[7], 5);
        // Edges touching node 2 of sample 0 are absent.
        assert_eq!(&g.edge_mask[..6], &[true, false, true, false, false, false]);
        assert_eq!(g.present_edges.len(), 2 + 6);
        assert!(!g.all_present);
    }
}
