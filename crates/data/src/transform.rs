//! Seeded transformations used by the thesis' test sets, and seeded mini-batching.
//!
//! - [`Dataset::permute_nodes`]: shuffle the node order of every sample (state, mask and edges
//!   move together), as in the thesis' Testset 4;
//! - [`Dataset::mask_nodes`] / [`Dataset::pad_nodes`]: remove a finger (mask it, zero its
//!   state, drop its edges) or append zero-padded absent nodes, as in Testset 3;
//! - [`Dataset::add_noise`]: Gaussian observation noise on the state of present nodes;
//! - [`shuffled_batches`] / [`sequential_batches`]: mini-batches of item indices.
//!
//! Every random choice draws from [`rng_for`]`(seed, purpose, sample or epoch)`, so results do
//! not depend on thread count or on which other samples are present.

use crate::dataset::{Dataset, DatasetParts, Dims};
use crate::error::{DataError, Result};
use crate::rng::{Gaussian, purpose, rng_for};

/// The nodes of finger `finger` when every finger has `points_per_finger` consecutive nodes
/// (the soft hand: 3 points per finger, tip first).
pub fn finger_nodes(finger: usize, points_per_finger: usize) -> Vec<usize> {
    (finger * points_per_finger..(finger + 1) * points_per_finger).collect()
}

/// A random permutation of `0..n` drawn from `(seed, PERMUTE, sample)` (Fisher–Yates).
pub fn node_permutation(n: usize, seed: u64, sample: u64) -> Vec<usize> {
    let mut g = Gaussian::new(rng_for(seed, purpose::PERMUTE, sample));
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = g.below(i as u64 + 1) as usize;
        p.swap(i, j);
    }
    p
}

fn check_permutation(p: &[usize], n: usize, sample: usize) -> Result<()> {
    let mut seen = vec![false; n];
    let ok = p.len() == n
        && p.iter().all(|&k| {
            if k < n && !seen[k] {
                seen[k] = true;
                true
            } else {
                false
            }
        });
    if ok {
        Ok(())
    } else {
        Err(DataError::InvalidArgument {
            field: "permutation",
            expected: format!("a permutation of 0..{n} for sample {sample}"),
            found: format!("{p:?}"),
        })
    }
}

impl Dataset {
    /// Reorders the nodes of each sample: new node `i` of sample `s` is old node `perms[s][i]`.
    /// State, mask and edges move together (`edges'[i][j] = edges[p[i]][p[j]]`), so the graph
    /// still describes the same physical connections. The order is recorded in the metadata key
    /// `node_order` (comma-separated old indices).
    pub fn permute_nodes_with(&self, perms: &[Vec<usize>]) -> Result<Dataset> {
        let d = self.dims();
        if perms.len() != d.samples {
            return Err(DataError::LengthMismatch {
                field: "permutations",
                expected: d.samples,
                found: perms.len(),
                shape: format!("[S={}]", d.samples),
            });
        }
        let n = d.nodes;
        let mut parts: DatasetParts = self.clone().into_parts();
        for (s, p) in perms.iter().enumerate() {
            check_permutation(p, n, s)?;
            for t in 0..d.frames {
                for (i, &old) in p.iter().enumerate() {
                    let dst = ((s * d.frames + t) * n + i) * d.state_dims;
                    parts.state[dst..dst + d.state_dims].copy_from_slice(self.state_at(s, t, old));
                }
            }
            let mask = self.sample_mask(s);
            if let Some(m) = parts.mask.as_mut() {
                for (i, &old) in p.iter().enumerate() {
                    m[s * n + i] = mask[old];
                }
            }
            if let (Some(dst), Some(src)) = (parts.edges.as_mut(), self.sample_edges(s)) {
                for (i, &pi) in p.iter().enumerate() {
                    for (j, &pj) in p.iter().enumerate() {
                        dst[(s * n + i) * n + j] = src[pi * n + pj];
                    }
                }
            }
            let order = p
                .iter()
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(",");
            parts.meta[s].extra.insert("node_order".into(), order);
        }
        Dataset::from_parts(parts)
    }

    /// [`Dataset::permute_nodes_with`] with a random permutation per sample, drawn from
    /// `(seed, PERMUTE, sample index)`. Returns the permuted set and the permutations.
    pub fn permute_nodes(&self, seed: u64) -> Result<(Dataset, Vec<Vec<usize>>)> {
        let perms: Vec<Vec<usize>> = (0..self.samples())
            .map(|s| node_permutation(self.dims().nodes, seed, s as u64))
            .collect();
        Ok((self.permute_nodes_with(&perms)?, perms))
    }

    /// Marks `nodes` absent in every sample: mask false, state zero, and every edge touching
    /// them removed (e.g. `finger_nodes(3, 3)` removes the fourth finger).
    pub fn mask_nodes(&self, nodes: &[usize]) -> Result<Dataset> {
        let d = self.dims();
        let n = d.nodes;
        if let Some(&bad) = nodes.iter().find(|&&k| k >= n) {
            return Err(DataError::IndexOutOfRange {
                field: "node",
                index: bad,
                len: n,
            });
        }
        let mut parts: DatasetParts = self.clone().into_parts();
        for s in 0..d.samples {
            for &k in nodes {
                if let Some(m) = parts.mask.as_mut() {
                    m[s * n + k] = false;
                }
                for t in 0..d.frames {
                    let i = ((s * d.frames + t) * n + k) * d.state_dims;
                    parts.state[i..i + d.state_dims].fill(0.0);
                }
                if let Some(e) = parts.edges.as_mut() {
                    for j in 0..n {
                        e[(s * n + k) * n + j] = 0;
                        e[(s * n + j) * n + k] = 0;
                    }
                }
            }
        }
        Dataset::from_parts(parts)
    }

    /// Appends absent, zero-filled nodes so that every sample has `total_nodes` nodes (a
    /// 3-finger hand padded to the 12 nodes of a 4-finger hand).
    pub fn pad_nodes(&self, total_nodes: usize) -> Result<Dataset> {
        let d = self.dims();
        if total_nodes < d.nodes {
            return Err(DataError::InvalidArgument {
                field: "total_nodes",
                expected: format!("at least the current {} nodes", d.nodes),
                found: total_nodes.to_string(),
            });
        }
        let (n0, n1) = (d.nodes, total_nodes);
        let nd = Dims { nodes: n1, ..d };
        nd.check_buffers()?;
        let mut state = vec![0.0f32; nd.state_len()];
        let mut mask = vec![false; nd.mask_len()];
        let mut edges = self.edges().map(|_| vec![0u8; nd.edges_len()]);
        for s in 0..d.samples {
            for t in 0..d.frames {
                let src = &self.sample_state(s)[t * n0 * d.state_dims..(t + 1) * n0 * d.state_dims];
                let dst = (s * d.frames + t) * n1 * d.state_dims;
                state[dst..dst + src.len()].copy_from_slice(src);
            }
            mask[s * n1..s * n1 + n0].copy_from_slice(self.sample_mask(s));
            if let (Some(dst), Some(src)) = (edges.as_mut(), self.sample_edges(s)) {
                for i in 0..n0 {
                    let row = (s * n1 + i) * n1;
                    dst[row..row + n0].copy_from_slice(&src[i * n0..(i + 1) * n0]);
                }
            }
        }
        let old = self.clone().into_parts();
        Dataset::from_parts(DatasetParts {
            dims: nd,
            state,
            edges,
            mask: Some(mask),
            ..old
        })
    }

    /// Adds independent `N(0, std²)` noise to every state value of present nodes (in the data
    /// set's units), drawn from `(seed, NOISE, sample index)`. Actions are left exact.
    pub fn add_noise(&self, std: f64, seed: u64) -> Result<Dataset> {
        if !(std.is_finite() && std >= 0.0) {
            return Err(DataError::InvalidArgument {
                field: "std",
                expected: "a finite standard deviation ≥ 0".into(),
                found: std.to_string(),
            });
        }
        let d = self.dims();
        let mut parts: DatasetParts = self.clone().into_parts();
        for s in 0..d.samples {
            let mut g = Gaussian::new(rng_for(seed, purpose::NOISE, s as u64));
            let mask = self.sample_mask(s);
            for t in 0..d.frames {
                for (n, &present) in mask.iter().enumerate() {
                    let i = ((s * d.frames + t) * d.nodes + n) * d.state_dims;
                    for v in &mut parts.state[i..i + d.state_dims] {
                        // Draw for absent nodes too, so a sample's noise does not depend on
                        // its mask.
                        let z = g.sample();
                        if present {
                            *v = (*v as f64 + std * z) as f32;
                        }
                    }
                }
            }
        }
        Dataset::from_parts(parts)
    }
}

/// Mini-batches of `0..items` in a seeded random order: the order of epoch `epoch` is drawn
/// from `(seed, SHUFFLE, epoch)`. With `drop_last` a final short batch is dropped.
pub fn shuffled_batches(
    items: usize,
    batch_size: usize,
    seed: u64,
    epoch: u64,
    drop_last: bool,
) -> Result<Vec<Vec<usize>>> {
    check_batch_size(batch_size)?;
    let mut g = Gaussian::new(rng_for(seed, purpose::SHUFFLE, epoch));
    let mut order: Vec<usize> = (0..items).collect();
    for i in (1..items).rev() {
        let j = g.below(i as u64 + 1) as usize;
        order.swap(i, j);
    }
    Ok(chunk(order, batch_size, drop_last))
}

/// Mini-batches of `0..items` in order (for evaluation).
pub fn sequential_batches(items: usize, batch_size: usize) -> Result<Vec<Vec<usize>>> {
    check_batch_size(batch_size)?;
    Ok(chunk((0..items).collect(), batch_size, false))
}

fn check_batch_size(batch_size: usize) -> Result<()> {
    if batch_size == 0 {
        return Err(DataError::InvalidArgument {
            field: "batch_size",
            expected: "at least 1".into(),
            found: "0".into(),
        });
    }
    Ok(())
}

fn chunk(order: Vec<usize>, batch_size: usize, drop_last: bool) -> Vec<Vec<usize>> {
    order
        .chunks(batch_size)
        .filter(|c| !drop_last || c.len() == batch_size)
        .map(|c| c.to_vec())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2 samples, 4 frames, 4 nodes of 2-D state where node k at frame t sits at (k, t);
    /// a chain 0–1–2 plus 2–3 (symmetric) in sample 0, a chain 0–1 in sample 1.
    fn chain() -> Dataset {
        let dims = Dims {
            samples: 2,
            frames: 4,
            nodes: 4,
            state_dims: 2,
            action_dims: 1,
        };
        let mut state = Vec::new();
        for s in 0..2 {
            for t in 0..4 {
                for k in 0..4 {
                    state.push(k as f32 + 10.0 * s as f32);
                    state.push(t as f32);
                }
            }
        }
        let mut edges = vec![0u8; 32];
        for (i, j) in [(0, 1), (1, 2), (2, 3)] {
            edges[i * 4 + j] = 1;
            edges[j * 4 + i] = 1;
        }
        edges[16 + 1] = 2;
        edges[16 + 4] = 2;
        Dataset::from_parts(DatasetParts {
            dims,
            state,
            actions: vec![0.5; 8],
            edges: Some(edges),
            ..DatasetParts::default()
        })
        .unwrap()
    }

    #[test]
    fn permutation_keeps_edges_consistent_with_positions() {
        let ds = chain();
        let (p, perms) = ds.permute_nodes(11).unwrap();
        assert!(perms.iter().any(|q| q != &vec![0, 1, 2, 3]));
        for (s, perm) in perms.iter().enumerate() {
            let n = 4;
            let e0 = ds.sample_edges(s).unwrap();
            let e1 = p.sample_edges(s).unwrap();
            // The node identity is its x coordinate: edges between identities are unchanged.
            let id = |d: &Dataset, k: usize| d.state_at(s, 0, k)[0] as usize % 10;
            for i in 0..n {
                for j in 0..n {
                    assert_eq!(e1[i * n + j], e0[id(&p, i) * n + id(&p, j)]);
                }
            }
            for t in 0..4 {
                for (i, &old) in perm.iter().enumerate() {
                    assert_eq!(p.state_at(s, t, i), ds.state_at(s, t, old));
                }
            }
            assert_eq!(p.edge_count(s), ds.edge_count(s));
        }
        // Inverting the permutation restores the original data.
        let inverse: Vec<Vec<usize>> = perms
            .iter()
            .map(|q| {
                let mut inv = vec![0; q.len()];
                for (i, &k) in q.iter().enumerate() {
                    inv[k] = i;
                }
                inv
            })
            .collect();
        let back = p.permute_nodes_with(&inverse).unwrap();
        assert_eq!(back.state(), ds.state());
        assert_eq!(back.edges(), ds.edges());
        // Same seed, same result; bad permutations are rejected.
        assert_eq!(ds.permute_nodes(11).unwrap().1, perms);
        assert!(matches!(
            ds.permute_nodes_with(&[vec![0, 1, 2, 2], vec![0, 1, 2, 3]]),
            Err(DataError::InvalidArgument { .. })
        ));
    }

    #[test]
    fn permutation_moves_masks_with_nodes() {
        let ds = chain().mask_nodes(&[3]).unwrap();
        let perms = vec![vec![3, 0, 1, 2], vec![1, 3, 0, 2]];
        let p = ds.permute_nodes_with(&perms).unwrap();
        assert_eq!(p.sample_mask(0), &[false, true, true, true]);
        assert_eq!(p.sample_mask(1), &[true, false, true, true]);
        assert_eq!(p.meta()[1].extra["node_order"], "1,3,0,2");
    }

    #[test]
    fn masking_a_finger_zeroes_it_and_removes_its_edges() {
        let ds = chain();
        let m = ds.mask_nodes(&finger_nodes(1, 2)).unwrap(); // nodes 2 and 3
        assert_eq!(m.sample_mask(0), &[true, true, false, false]);
        assert!(m.state_at(0, 2, 3).iter().all(|&v| v == 0.0));
        assert_eq!(m.state_at(0, 2, 1), ds.state_at(0, 2, 1));
        assert_eq!(m.edge_count(0), Some(2)); // only 0–1 left
        assert!(matches!(
            ds.mask_nodes(&[4]),
            Err(DataError::IndexOutOfRange { index: 4, .. })
        ));
    }

    #[test]
    fn padding_appends_absent_nodes() {
        let ds = chain();
        let p = ds.pad_nodes(6).unwrap();
        assert_eq!(p.dims().nodes, 6);
        assert_eq!(p.sample_mask(1), &[true, true, true, true, false, false]);
        assert_eq!(p.state_at(1, 3, 2), ds.state_at(1, 3, 2));
        assert_eq!(p.state_at(1, 3, 5), &[0.0, 0.0]);
        assert_eq!(p.edge_count(0), ds.edge_count(0));
        assert_eq!(p.sample_edges(1).unwrap()[1], 2);
        assert_eq!(p.sample_edges(1).unwrap()[6], 2);
        assert!(ds.pad_nodes(3).is_err());
        assert!(matches!(
            ds.pad_nodes(usize::MAX),
            Err(DataError::InvalidArgument { field: "dims", .. })
        ));
    }

    #[test]
    fn noise_is_seeded_and_has_the_right_scale() {
        let ds = chain().mask_nodes(&[0]).unwrap();
        let a = ds.add_noise(0.5, 3).unwrap();
        assert_eq!(a, ds.add_noise(0.5, 3).unwrap());
        assert_ne!(a, ds.add_noise(0.5, 4).unwrap());
        assert_eq!(a.actions(), ds.actions());
        assert!(a.state_at(0, 1, 0).iter().all(|&v| v == 0.0)); // absent node untouched
        let diffs: Vec<f64> = a
            .state()
            .iter()
            .zip(ds.state())
            .map(|(x, y)| (x - y) as f64)
            .filter(|d| *d != 0.0)
            .collect();
        assert_eq!(diffs.len(), 2 * 4 * 3 * 2);
        let var = diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64;
        assert!(var > 0.1 && var < 0.5, "variance {var}");
        assert!(ds.add_noise(-1.0, 0).is_err());
        // Noise of one sample does not depend on the other samples.
        let alone = ds.select(&[1]).unwrap().add_noise(0.5, 3).unwrap();
        assert_ne!(alone.sample_state(0), a.sample_state(1)); // index-keyed: sample 0 stream
        // Another sample 0 (here a copy of sample 1) leaves sample 1's noisy state as it was.
        assert_ne!(ds.sample_state(0), ds.sample_state(1));
        let other_first = ds.select(&[1, 1]).unwrap().add_noise(0.5, 3).unwrap();
        assert_eq!(other_first.sample_state(1), a.sample_state(1));
        assert_ne!(other_first.sample_state(0), a.sample_state(0));
    }

    #[test]
    fn batches_cover_every_item_once() {
        let b = shuffled_batches(10, 3, 5, 0, false).unwrap();
        assert_eq!(b.len(), 4);
        let mut all: Vec<usize> = b.concat();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(b, shuffled_batches(10, 3, 5, 0, false).unwrap());
        assert_ne!(b, shuffled_batches(10, 3, 5, 1, false).unwrap());
        assert_eq!(shuffled_batches(10, 3, 5, 0, true).unwrap().len(), 3);
        assert_eq!(
            sequential_batches(5, 2).unwrap(),
            vec![vec![0, 1], vec![2, 3], vec![4]]
        );
        assert!(shuffled_batches(3, 0, 0, 0, false).is_err());
    }
}
