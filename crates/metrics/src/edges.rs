//! Connectivity metrics over directed edges: accuracy, precision, recall, F1, per sample and
//! pooled, with fixed labels and under the best permutation of edge-type labels.
//!
//! # Edge layout (NRI order)
//!
//! The graph over `N` nodes is fully connected and directed without self-loops, `E = N(N − 1)`
//! edges. Edge `e` is the pair `(i, j)`, `i ≠ j`, enumerated **row-major** over the `N × N`
//! adjacency with the diagonal skipped: `e = i·(N − 1) + (j if j < i else j − 1)`. `i` is the
//! **receiver** and `j` the **sender** (NRI's `rel_rec`/`rel_send`; PyG `dst = i`, `src = j`), and
//! the label of edge `e` is `adjacency[i][j]`. Edge-valued inputs are `[B, E]`, sample-major.
//! [`matrix_to_edges`] / [`edges_to_matrix`] convert from/to `[B, N, N]`, [`argmax_types`] turns
//! edge-type probabilities `[B, E, K]` into labels, [`labels_from_float`] turns a float adjacency
//! (e.g. a float64 `.npy` file) into labels.
//!
//! # Definitions
//!
//! Labels are edge types `0..K`; type `0` means "no edge". For every sample the metrics count the
//! edges whose receiver and sender are both present (edges touching a masked node are ignored;
//! the diagonal never appears). With `C[t][p]` the number of counted edges of true type `t`
//! predicted as type `p` (the [`Confusion`] matrix):
//!
//! * `accuracy = Σ_t C[t][t] / Σ C` — multi-class: the predicted type must equal the true type;
//! * an edge is **present** when its type is `≠ 0`, for any `K`. Then
//!   `TP = Σ_{t≠0, p≠0} C[t][p]` (a present edge predicted present, whatever its non-zero type),
//!   `FN = Σ_{t≠0} C[t][0]`, `FP = Σ_{p≠0} C[0][p]`, `TN = C[0][0]`;
//! * `presence_accuracy = (TP + TN) / Σ C` (equal to `accuracy` for `K = 2`);
//! * `precision = TP / (TP + FP)`, `recall = TP / (TP + FN)`,
//!   `F1 = 2·TP / (2·TP + FP + FN)` — the harmonic mean of precision and recall (thesis
//!   Eq. 6.3), written so that it is also defined (as 0) when `TP = 0` but `FP + FN > 0`.
//!
//! A ratio whose denominator is zero is `None` (e.g. precision of a sample with no predicted
//! edge), never a silent 0 or NaN.
//!
//! *Per sample* scores use one sample's confusion; *pooled* scores sum the confusions of all
//! samples first (micro average); *sample means* average the per-sample scores over the samples
//! where they are defined (macro average).
//!
//! # Permutation invariance
//!
//! An unsupervised model learns edge types without names: it may use type 1 for "no edge" and 0
//! for "edge" (the thesis' "equal but opposite" graphs), scoring near zero under fixed labels.
//! The permutation-invariant scores apply to the predicted labels the permutation `π` of
//! `0..K` (predicted `p` is read as `π[p]`) that maximises the **pooled** number of correct
//! labels over the whole evaluation set (ties: higher pooled F1, then the lexicographically first
//! permutation, so the identity wins a full tie). One permutation is chosen per evaluation, not
//! per sample, because the meaning of a learned type is a property of the model; choosing per
//! sample would reward random graphs. All `K!` permutations are searched (for `K = 2`, the
//! identity and the swap), for `K ≤` [`MAX_PERMUTATION_TYPES`].
//!
//! Because the permutation maximises accuracy, not F1, its F1 can be *below* the fixed-label
//! F1 on a sparse graph: of the hand's 132 directed edges 16 exist, so a model that types all
//! 16 and 84 of the 116 non-edges as 1 scores a fixed-label F1 of 0.28, but the swap is more
//! accurate (84 correct labels against 48) and has F1 0. Report both.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result, check_finite, check_len, check_min, checked_len};

/// Largest number of edge types for which the `K!` permutation search is run (8! = 40 320).
pub const MAX_PERMUTATION_TYPES: usize = 8;

/// Largest number of edge types `K` any edge metric accepts (a `K × K` confusion matrix is
/// kept per sample; a mistyped `K` of 10^5 would ask for 80 GB each).
pub const MAX_EDGE_TYPES: usize = 256;

/// Number of directed edges without self-loops, `N(N − 1)` (0 for `N ≤ 1`; `usize::MAX` where
/// the product overflows, which no shape check then accepts).
pub fn num_edges(nodes: usize) -> usize {
    nodes.saturating_mul(nodes.saturating_sub(1))
}

/// `(receiver i, sender j)` of edge `e` in NRI order, or `None` if `e ≥ N(N − 1)`.
pub fn edge_endpoints(nodes: usize, e: usize) -> Option<(usize, usize)> {
    if e >= num_edges(nodes) {
        return None;
    }
    let i = e / (nodes - 1);
    let r = e % (nodes - 1);
    let j = if r < i { r } else { r + 1 };
    Some((i, j))
}

/// Index of the edge with receiver `i` and sender `j` in NRI order, or `None` if `i == j` or an
/// index is out of range.
pub fn edge_id(nodes: usize, receiver: usize, sender: usize) -> Option<usize> {
    if receiver >= nodes || sender >= nodes || receiver == sender {
        return None;
    }
    let r = if sender < receiver {
        sender
    } else {
        sender - 1
    };
    Some(receiver * (nodes - 1) + r)
}

/// Converts `[B, N, N]` adjacency values (`matrix[b][i][j]`, receiver `i`, sender `j`) to
/// `[B, E]` in NRI edge order, dropping the diagonal.
pub fn matrix_to_edges<T: Copy>(matrix: &[T], batch: usize, nodes: usize) -> Result<Vec<T>> {
    check_len(
        "matrix",
        matrix.len(),
        &[("B", batch), ("N", nodes), ("N", nodes)],
    )?;
    let mut out = Vec::with_capacity(batch * num_edges(nodes));
    for b in 0..batch {
        for i in 0..nodes {
            for j in 0..nodes {
                if i != j {
                    out.push(matrix[(b * nodes + i) * nodes + j]);
                }
            }
        }
    }
    Ok(out)
}

/// Converts `[B, E]` edge values in NRI order back to `[B, N, N]`, writing `diagonal` on the
/// diagonal (`N ≥ 2`).
pub fn edges_to_matrix<T: Copy>(
    edges: &[T],
    batch: usize,
    nodes: usize,
    diagonal: T,
) -> Result<Vec<T>> {
    // At least 2 nodes: with 1 there are no edges, so any batch passed the length check (a
    // matrix of `usize::MAX` samples overflowed its allocation). From 2 on the matrix has
    // at most twice the values of `edges`.
    check_min("nodes", nodes, 2)?;
    let e = num_edges(nodes);
    check_len("edges", edges.len(), &[("B", batch), ("E", e)])?;
    let len = checked_len("matrix", &[("B", batch), ("N", nodes), ("N", nodes)])?;
    let mut out = vec![diagonal; len];
    for b in 0..batch {
        for (k, &v) in edges[b * e..(b + 1) * e].iter().enumerate() {
            let (i, j) = edge_endpoints(nodes, k).ok_or(MetricsError::ShapeOverflow {
                field: "edges",
                shape: format!("[E={e}]"),
            })?;
            out[(b * nodes + i) * nodes + j] = v;
        }
    }
    Ok(out)
}

/// Converts float labels (e.g. a float64 0/1 adjacency) to integer labels; every value must be a
/// finite non-negative integer.
pub fn labels_from_float<F: Copy + Into<f64>>(values: &[F]) -> Result<Vec<usize>> {
    values
        .iter()
        .enumerate()
        .map(|(index, &v)| {
            let x: f64 = v.into();
            if x.is_finite() && x >= 0.0 && x.fract() == 0.0 && x < usize::MAX as f64 {
                Ok(x as usize)
            } else {
                Err(MetricsError::NotALabel {
                    field: "values",
                    index,
                    value: x,
                })
            }
        })
        .collect()
}

/// Most probable edge type per edge from probabilities or logits `[B, E, K]` (sample-major, then
/// edge, then type). Ties go to the lowest type; non-finite values are an error.
pub fn argmax_types(
    probs: &[f32],
    batch: usize,
    edges: usize,
    num_types: usize,
) -> Result<Vec<usize>> {
    check_min("num_types", num_types, 1)?;
    check_len(
        "probs",
        probs.len(),
        &[("B", batch), ("E", edges), ("K", num_types)],
    )?;
    check_finite("probs", probs)?;
    Ok(probs
        .chunks_exact(num_types)
        .map(|row| {
            let mut best = 0;
            for (k, &v) in row.iter().enumerate() {
                if v > row[best] {
                    best = k;
                }
            }
            best
        })
        .collect())
}

/// A borrowed batch of predicted and true edge types, both `[B, E]` in NRI edge order.
///
/// Labels may be any unsigned integer type that converts to `usize` (`u8`, `u16`, `usize`,
/// `bool`); each must be below `num_types`. `node_mask` is `[B, N]` with `true` = present; an edge
/// is counted only if its receiver and sender are both present.
#[derive(Debug, Clone, Copy)]
pub struct EdgeView<'a, P, G> {
    /// Predicted edge types `[B, E]`.
    pub pred: &'a [P],
    /// Ground-truth edge types `[B, E]`.
    pub truth: &'a [G],
    /// Number of samples `B`.
    pub batch: usize,
    /// Number of nodes `N` (`E = N(N − 1)`).
    pub nodes: usize,
    /// Number of edge types `K` (≥ 2); type 0 is "no edge".
    pub num_types: usize,
    /// Optional node mask `[B, N]`, `true` = present.
    pub node_mask: Option<&'a [bool]>,
}

impl<'a, P: Copy + Into<usize>, G: Copy + Into<usize>> EdgeView<'a, P, G> {
    /// A view without a node mask.
    pub fn new(
        pred: &'a [P],
        truth: &'a [G],
        batch: usize,
        nodes: usize,
        num_types: usize,
    ) -> Self {
        Self {
            pred,
            truth,
            batch,
            nodes,
            num_types,
            node_mask: None,
        }
    }

    /// The same view with a node mask `[B, N]` (`true` = present).
    pub fn with_mask(mut self, node_mask: &'a [bool]) -> Self {
        self.node_mask = Some(node_mask);
        self
    }

    /// Checks dimensions (at least 1 sample, 2 nodes — a single node has no edge — and
    /// 2..=[`MAX_EDGE_TYPES`] types), lengths and label ranges.
    pub fn validate(&self) -> Result<()> {
        check_min("batch", self.batch, 1)?;
        check_min("nodes", self.nodes, 2)?;
        check_types(self.num_types)?;
        let shape = [("B", self.batch), ("E", num_edges(self.nodes))];
        check_len("pred", self.pred.len(), &shape)?;
        check_len("truth", self.truth.len(), &shape)?;
        if let Some(mask) = self.node_mask {
            check_len(
                "node_mask",
                mask.len(),
                &[("B", self.batch), ("N", self.nodes)],
            )?;
        }
        check_labels("pred", self.pred, self.num_types)?;
        check_labels("truth", self.truth, self.num_types)?;
        Ok(())
    }

    /// One [`Confusion`] per sample, counting only edges between present nodes.
    pub fn confusions(&self) -> Result<Vec<Confusion>> {
        self.validate()?;
        let n = self.nodes;
        let e = num_edges(n);
        let present = |b: usize, v: usize| self.node_mask.is_none_or(|m| m[b * n + v]);
        let mut out = Vec::with_capacity(self.batch);
        for b in 0..self.batch {
            let mut c = Confusion::new(self.num_types);
            for k in 0..e {
                let i = k / (n - 1);
                let r = k % (n - 1);
                let j = if r < i { r } else { r + 1 };
                if present(b, i) && present(b, j) {
                    let idx = b * e + k;
                    c.add(self.truth[idx].into(), self.pred[idx].into());
                }
            }
            out.push(c);
        }
        Ok(out)
    }
}

/// `K` in `2..=MAX_EDGE_TYPES`.
fn check_types(num_types: usize) -> Result<()> {
    check_min("num_types", num_types, 2)?;
    if num_types > MAX_EDGE_TYPES {
        return Err(MetricsError::TooManyEdgeTypes {
            num_types,
            max: MAX_EDGE_TYPES,
        });
    }
    Ok(())
}

fn check_labels<T: Copy + Into<usize>>(
    field: &'static str,
    labels: &[T],
    num_types: usize,
) -> Result<()> {
    match labels.iter().position(|&l| l.into() >= num_types) {
        None => Ok(()),
        Some(index) => Err(MetricsError::LabelOutOfRange {
            field,
            index,
            label: labels[index].into(),
            num_types,
        }),
    }
}

/// A `K × K` confusion matrix: `counts[t·K + p]` edges of true type `t` predicted as type `p`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    /// Number of edge types `K`.
    pub num_types: usize,
    /// Row-major `[true type][predicted type]` counts.
    pub counts: Vec<u64>,
}

impl Confusion {
    /// An empty `K × K` matrix (no counts at all if `K` is above [`MAX_EDGE_TYPES`]: nothing
    /// can then be added, and [`Confusion::validate`] and [`EdgeMetrics::from_confusions`]
    /// refuse it).
    pub fn new(num_types: usize) -> Self {
        let len = if num_types <= MAX_EDGE_TYPES {
            num_types * num_types
        } else {
            0
        };
        Self {
            num_types,
            counts: vec![0; len],
        }
    }

    /// Checks the invariants a deserialised or hand-built matrix may break: `K` at most
    /// [`MAX_EDGE_TYPES`], `K²` counts, and a total of at most `u64::MAX / 2` (so that every
    /// count the scores add up, `2·TP` included, fits).
    pub fn validate(&self) -> Result<()> {
        if self.num_types > MAX_EDGE_TYPES {
            return Err(MetricsError::TooManyEdgeTypes {
                num_types: self.num_types,
                max: MAX_EDGE_TYPES,
            });
        }
        let want = self.num_types.checked_mul(self.num_types);
        if want != Some(self.counts.len()) {
            return Err(MetricsError::LengthMismatch {
                field: "confusion counts",
                shape: format!("[K={0}, K={0}]", self.num_types),
                expected: want.unwrap_or(usize::MAX),
                found: self.counts.len(),
            });
        }
        let total = self
            .counts
            .iter()
            .try_fold(0u64, |acc, &c| acc.checked_add(c));
        if total.is_none_or(|t| t > u64::MAX / 2) {
            return Err(MetricsError::InvalidParameter {
                name: "confusion counts",
                reason: format!(
                    "they add up to more than {} edges (u64::MAX / 2): not a real count",
                    u64::MAX / 2
                ),
            });
        }
        Ok(())
    }

    /// Counts one edge. Labels must be below `num_types` (checked by [`EdgeView::validate`]);
    /// out-of-range labels are ignored.
    pub fn add(&mut self, truth: usize, pred: usize) {
        if truth < self.num_types
            && pred < self.num_types
            && let Some(c) = self.counts.get_mut(truth * self.num_types + pred)
        {
            *c += 1;
        }
    }

    /// Count of edges of true type `t` predicted as `p` (0 if out of range).
    pub fn get(&self, truth: usize, pred: usize) -> u64 {
        if truth < self.num_types && pred < self.num_types {
            self.counts
                .get(truth * self.num_types + pred)
                .copied()
                .unwrap_or(0)
        } else {
            0
        }
    }

    /// Adds `other`'s counts; a matrix of another `K` (or of the wrong length) is an error
    /// (it used to add nothing, silently).
    pub fn merge(&mut self, other: &Confusion) -> Result<()> {
        if other.num_types != self.num_types {
            return Err(MetricsError::Mismatch {
                what: "num_types",
                expected: self.num_types,
                found: other.num_types,
            });
        }
        self.validate()?;
        other.validate()?;
        let mut sum = self.clone();
        for (a, b) in sum.counts.iter_mut().zip(&other.counts) {
            *a = a.saturating_add(*b);
        }
        // The sum must be a valid matrix too (nothing is changed if it is not).
        sum.validate()?;
        *self = sum;
        Ok(())
    }

    /// Number of counted edges (saturating: a matrix that [`Confusion::validate`] accepts
    /// never reaches the limit).
    pub fn total(&self) -> u64 {
        self.counts
            .iter()
            .fold(0u64, |acc, &c| acc.saturating_add(c))
    }

    /// Number of edges whose predicted type equals the true type.
    pub fn correct(&self) -> u64 {
        (0..self.num_types).fold(0u64, |acc, t| acc.saturating_add(self.get(t, t)))
    }

    /// The matrix after relabelling predictions: predicted `p` becomes `perm[p]`.
    /// `perm` must be a permutation of `0..K`.
    pub fn permuted(&self, perm: &[usize]) -> Confusion {
        let k = self.num_types;
        let mut out = Confusion::new(k);
        for t in 0..k {
            for (p, &q) in perm.iter().enumerate().take(k) {
                if q < k
                    && let Some(c) = out.counts.get_mut(t * k + q)
                {
                    *c += self.get(t, p);
                }
            }
        }
        out
    }

    /// The scores of this matrix (see the module docs for the formulas).
    pub fn scores(&self) -> EdgeScores {
        let k = self.num_types;
        let tn = self.get(0, 0);
        let mut tp = 0;
        let mut fp = 0;
        let mut fn_ = 0;
        for t in 0..k {
            for p in 0..k {
                let c = self.get(t, p);
                // (saturating: see `total`)
                match (t != 0, p != 0) {
                    (true, true) => tp = c.saturating_add(tp),
                    (true, false) => fn_ = c.saturating_add(fn_),
                    (false, true) => fp = c.saturating_add(fp),
                    (false, false) => {}
                }
            }
        }
        let total = self.total();
        let correct = self.correct();
        EdgeScores {
            edges: total,
            correct,
            tp,
            fp,
            tn,
            fn_,
            accuracy: ratio(correct, total),
            presence_accuracy: ratio(tp.saturating_add(tn), total),
            precision: ratio(tp, tp.saturating_add(fp)),
            recall: ratio(tp, tp.saturating_add(fn_)),
            f1: ratio(
                tp.saturating_mul(2),
                tp.saturating_mul(2).saturating_add(fp).saturating_add(fn_),
            ),
        }
    }
}

fn ratio(num: u64, den: u64) -> Option<f64> {
    (den > 0).then(|| num as f64 / den as f64)
}

/// Counts and scores of one confusion matrix (one sample, or pooled).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeScores {
    /// Number of counted edges.
    pub edges: u64,
    /// Edges whose predicted type equals the true type.
    pub correct: u64,
    /// True positives: present (type ≠ 0) and predicted present.
    pub tp: u64,
    /// False positives: absent (type 0) but predicted present.
    pub fp: u64,
    /// True negatives: absent and predicted absent.
    pub tn: u64,
    /// False negatives: present but predicted absent.
    #[serde(rename = "fn")]
    pub fn_: u64,
    /// Multi-class accuracy `correct / edges`.
    pub accuracy: Option<f64>,
    /// Binary accuracy of presence `(TP + TN) / edges`.
    pub presence_accuracy: Option<f64>,
    /// `TP / (TP + FP)`.
    pub precision: Option<f64>,
    /// `TP / (TP + FN)`.
    pub recall: Option<f64>,
    /// `2·TP / (2·TP + FP + FN)`.
    pub f1: Option<f64>,
}

/// Means of per-sample scores over the samples where each score is defined (macro average).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeanScores {
    /// Mean per-sample multi-class accuracy.
    pub accuracy: Option<f64>,
    /// Mean per-sample presence accuracy.
    pub presence_accuracy: Option<f64>,
    /// Mean per-sample precision.
    pub precision: Option<f64>,
    /// Mean per-sample recall.
    pub recall: Option<f64>,
    /// Mean per-sample F1.
    pub f1: Option<f64>,
}

fn mean_defined(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let (sum, n) = values
        .flatten()
        .fold((0.0f64, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

impl MeanScores {
    /// Macro averages of `per_sample`.
    pub fn of(per_sample: &[EdgeScores]) -> Self {
        Self {
            accuracy: mean_defined(per_sample.iter().map(|s| s.accuracy)),
            presence_accuracy: mean_defined(per_sample.iter().map(|s| s.presence_accuracy)),
            precision: mean_defined(per_sample.iter().map(|s| s.precision)),
            recall: mean_defined(per_sample.iter().map(|s| s.recall)),
            f1: mean_defined(per_sample.iter().map(|s| s.f1)),
        }
    }
}

/// Scores of a batch under one labelling of the predicted types.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelledScores {
    /// The relabelling applied: predicted type `p` was read as `permutation[p]` (identity for
    /// fixed labels).
    pub permutation: Vec<usize>,
    /// Scores of every sample.
    pub per_sample: Vec<EdgeScores>,
    /// Scores of the summed confusion matrix (micro average).
    pub pooled: EdgeScores,
    /// Means of the per-sample scores (macro average).
    pub sample_mean: MeanScores,
}

impl LabelledScores {
    /// Scores of `per_sample` confusions after relabelling by `permutation`, which must be a
    /// permutation of `0..num_types` (anything else merged or dropped classes, silently).
    pub fn under(
        per_sample: &[Confusion],
        num_types: usize,
        permutation: &[usize],
    ) -> Result<Self> {
        let mut sorted = permutation.to_vec();
        sorted.sort_unstable();
        if sorted.len() != num_types || sorted.iter().enumerate().any(|(i, &p)| i != p) {
            return Err(MetricsError::InvalidParameter {
                name: "permutation",
                reason: format!("need a permutation of 0..{num_types}, found {permutation:?}"),
            });
        }
        let permuted: Vec<Confusion> = per_sample.iter().map(|c| c.permuted(permutation)).collect();
        let pooled = pool(&permuted, num_types)?;
        let per_sample: Vec<EdgeScores> = permuted.iter().map(Confusion::scores).collect();
        Ok(Self {
            permutation: permutation.to_vec(),
            sample_mean: MeanScores::of(&per_sample),
            pooled: pooled.scores(),
            per_sample,
        })
    }
}

fn pool(confusions: &[Confusion], num_types: usize) -> Result<Confusion> {
    let mut pooled = Confusion::new(num_types);
    for c in confusions {
        pooled.merge(c)?;
    }
    Ok(pooled)
}

/// Fixed-label and permutation-invariant connectivity scores of one evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeMetrics {
    /// Number of edge types `K`.
    pub num_types: usize,
    /// Scores with the predicted labels taken at face value (supervised models).
    pub fixed: LabelledScores,
    /// Scores under the best label permutation (unsupervised models); `permutation` says which.
    pub best_permutation: LabelledScores,
}

impl EdgeMetrics {
    /// Computes both scorings of `view` (see the module docs).
    pub fn compute<P: Copy + Into<usize>, G: Copy + Into<usize>>(
        view: &EdgeView<'_, P, G>,
    ) -> Result<Self> {
        if view.num_types > MAX_PERMUTATION_TYPES {
            return Err(MetricsError::TooManyEdgeTypes {
                num_types: view.num_types,
                max: MAX_PERMUTATION_TYPES,
            });
        }
        Self::from_confusions(&view.confusions()?, view.num_types)
    }

    /// Both scorings from per-sample confusion matrices, e.g. the concatenated
    /// [`EdgeView::confusions`] of every batch of a test set (the permutation is then chosen on
    /// the whole set, as it must be). Every matrix must have `num_types` types.
    pub fn from_confusions(per_sample: &[Confusion], num_types: usize) -> Result<Self> {
        check_types(num_types)?;
        if let Some(c) = per_sample.iter().find(|c| c.num_types != num_types) {
            return Err(MetricsError::Mismatch {
                what: "num_types",
                expected: num_types,
                found: c.num_types,
            });
        }
        for c in per_sample {
            c.validate()?;
        }
        let perm = best_permutation(&pool(per_sample, num_types)?)?;
        let identity: Vec<usize> = (0..num_types).collect();
        Ok(Self {
            num_types,
            fixed: LabelledScores::under(per_sample, num_types, &identity)?,
            best_permutation: LabelledScores::under(per_sample, num_types, &perm)?,
        })
    }
}

/// Fixed-label scores only (any `K`, no permutation search).
pub fn fixed_label_scores<P: Copy + Into<usize>, G: Copy + Into<usize>>(
    view: &EdgeView<'_, P, G>,
) -> Result<LabelledScores> {
    let confusions = view.confusions()?;
    let identity: Vec<usize> = (0..view.num_types).collect();
    LabelledScores::under(&confusions, view.num_types, &identity)
}

/// The permutation `π` of `0..K` maximising the number of correct labels of
/// `pooled.permuted(π)`; ties go to the higher F1, then to the lexicographically first `π`.
pub fn best_permutation(pooled: &Confusion) -> Result<Vec<usize>> {
    let k = pooled.num_types;
    check_min("num_types", k, 1)?;
    if k > MAX_PERMUTATION_TYPES {
        return Err(MetricsError::TooManyEdgeTypes {
            num_types: k,
            max: MAX_PERMUTATION_TYPES,
        });
    }
    let key = |perm: &[usize]| {
        let s = pooled.permuted(perm).scores();
        (s.correct, s.f1.unwrap_or(-1.0))
    };
    let mut perm: Vec<usize> = (0..k).collect();
    let mut best = perm.clone();
    let mut best_key = key(&perm);
    while next_permutation(&mut perm) {
        let cand = key(&perm);
        if cand.0 > best_key.0 || (cand.0 == best_key.0 && cand.1 > best_key.1) {
            best_key = cand;
            best.clone_from(&perm);
        }
    }
    Ok(best)
}

/// Advances `v` to the next permutation in lexicographic order; `false` after the last.
fn next_permutation(v: &mut [usize]) -> bool {
    let n = v.len();
    if n < 2 {
        return false;
    }
    let mut i = n - 1;
    while i > 0 && v[i - 1] >= v[i] {
        i -= 1;
    }
    if i == 0 {
        return false;
    }
    let mut j = n - 1;
    while v[j] <= v[i - 1] {
        j -= 1;
    }
    v.swap(i - 1, j);
    v[i..].reverse();
    true
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// A confusion matrix is public data (built by hand, read from JSON): one that breaks its
    /// `K²` invariant, of another `K`, or a relabelling that is no permutation, is an error
    /// (they panicked, or merged and dropped counts silently).
    #[test]
    fn broken_confusions_and_non_permutations_are_errors() {
        let short = Confusion {
            num_types: 2,
            counts: vec![1],
        };
        assert_eq!(short.get(1, 1), 0);
        short.scores();
        assert!(EdgeMetrics::from_confusions(std::slice::from_ref(&short), 2).is_err());
        let mut huge = Confusion::new(1 << 33);
        huge.add(1, 0);
        assert_eq!(huge.total(), 0);
        let mut two = Confusion::new(2);
        two.add(1, 1);
        assert!(two.merge(&Confusion::new(3)).is_err());
        assert!(two.merge(&short).is_err());
        two.merge(&two.clone()).unwrap();
        assert_eq!(two.get(1, 1), 2);
        let c = [two];
        assert!(LabelledScores::under(&c, 2, &[0, 0]).is_err());
        assert!(LabelledScores::under(&c, 2, &[1]).is_err());
        assert_eq!(
            LabelledScores::under(&c, 2, &[1, 0]).unwrap().pooled,
            c[0].permuted(&[1, 0]).scores()
        );
    }

    /// The thesis' hand: 4 fingers of 3 points (tip, middle, base), chains in both directions.
    fn hand_adjacency(fingers: usize) -> Vec<u8> {
        let n = 12;
        let mut a = vec![0u8; n * n];
        for f in 0..fingers {
            for (u, v) in [(0, 1), (1, 2)] {
                let (x, y) = (3 * f + u, 3 * f + v);
                a[x * n + y] = 1;
                a[y * n + x] = 1;
            }
        }
        a
    }

    #[test]
    fn edge_order_round_trips() {
        let n = 5;
        assert_eq!(num_edges(n), 20);
        assert_eq!(edge_endpoints(n, 0), Some((0, 1)));
        assert_eq!(edge_endpoints(n, 3), Some((0, 4)));
        assert_eq!(edge_endpoints(n, 4), Some((1, 0)));
        assert_eq!(edge_endpoints(n, 5), Some((1, 2)));
        assert_eq!(edge_endpoints(n, 19), Some((4, 3)));
        assert_eq!(edge_endpoints(n, 20), None);
        for e in 0..20 {
            let (i, j) = edge_endpoints(n, e).unwrap();
            assert_eq!(edge_id(n, i, j), Some(e));
        }
        assert_eq!(edge_id(n, 2, 2), None);
        assert_eq!(edge_id(n, 5, 0), None);
        let m: Vec<u32> = (0..2 * 25).collect();
        let e = matrix_to_edges(&m, 2, 5).unwrap();
        assert_eq!(e.len(), 40);
        assert_eq!(&e[..5], &[1, 2, 3, 4, 5]); // row 0 without (0,0); then (1,0)=5
        assert_eq!(e[20], 26); // sample 1, (0,1)
        let back = edges_to_matrix(&e, 2, 5, 999).unwrap();
        for b in 0..2 {
            for i in 0..5 {
                for j in 0..5 {
                    let want = if i == j { 999 } else { m[(b * 5 + i) * 5 + j] };
                    assert_eq!(back[(b * 5 + i) * 5 + j], want);
                }
            }
        }
        assert!(matrix_to_edges(&m[..49], 2, 5).is_err());
        assert!(edges_to_matrix(&e[..39], 2, 5, 0).is_err());
    }

    #[test]
    fn float_labels_and_argmax() {
        assert_eq!(
            labels_from_float(&[0.0f64, 1.0, 2.0]).unwrap(),
            vec![0, 1, 2]
        );
        assert!(matches!(
            labels_from_float(&[0.0f32, 0.5]),
            Err(MetricsError::NotALabel { index: 1, .. })
        ));
        assert!(labels_from_float(&[-1.0f64]).is_err());
        assert!(labels_from_float(&[f64::NAN]).is_err());
        let p = [0.1f32, 0.9, 0.7, 0.3, 0.5, 0.5];
        assert_eq!(argmax_types(&p, 1, 3, 2).unwrap(), vec![1, 0, 0]);
        assert!(argmax_types(&p, 1, 2, 2).is_err());
        assert!(argmax_types(&[f32::NAN, 0.0], 1, 1, 2).is_err());
    }

    /// Hand-computed counts on N = 3 (E = 6) with K = 2.
    #[test]
    fn binary_scores_hand_computed() {
        // edges: (0,1) (0,2) (1,0) (1,2) (2,0) (2,1)
        let truth = [1u8, 0, 1, 1, 0, 1];
        let pred = [1u8, 1, 0, 1, 0, 0];
        let m = EdgeMetrics::compute(&EdgeView::new(&pred, &truth, 1, 3, 2)).unwrap();
        let s = &m.fixed.pooled;
        // TP: (0,1),(1,2) = 2; FP: (0,2) = 1; FN: (1,0),(2,1) = 2; TN: (2,0) = 1.
        assert_eq!((s.tp, s.fp, s.fn_, s.tn), (2, 1, 2, 1));
        assert_eq!(s.accuracy, Some(0.5));
        assert_eq!(s.presence_accuracy, Some(0.5));
        assert_eq!(s.precision, Some(2.0 / 3.0));
        assert_eq!(s.recall, Some(0.5));
        // 2·(2/3·1/2)/(2/3 + 1/2) = 4/7
        assert!((s.f1.unwrap() - 4.0 / 7.0).abs() < 1e-15);
        // Swapped, pred reads [0,0,1,0,1,1]: also 3 correct and TP 2, FP 1, FN 2 (F1 4/7):
        // a full tie, so the lexicographically first permutation, the identity, wins.
        assert_eq!(m.best_permutation.permutation, vec![0, 1]);
    }

    #[test]
    fn masked_nodes_drop_their_edges() {
        // N = 3; node 2 masked → only (0,1) and (1,0) counted.
        let truth = [1u8, 1, 1, 1, 1, 1];
        let pred = [1u8, 0, 0, 0, 0, 0];
        let mask = [true, true, false];
        let v = EdgeView::new(&pred, &truth, 1, 3, 2).with_mask(&mask);
        let s = fixed_label_scores(&v).unwrap().pooled;
        assert_eq!(s.edges, 2);
        assert_eq!((s.tp, s.fp, s.fn_, s.tn), (1, 0, 1, 0));
        assert_eq!(s.f1, Some(2.0 / 3.0));
    }

    /// The thesis' "equal but opposite" graph: fixed-label F1 0, permutation-invariant F1 1.
    #[test]
    fn exactly_swapped_labels() {
        let adj = hand_adjacency(4);
        let truth = matrix_to_edges(&adj, 1, 12).unwrap();
        assert_eq!(truth.iter().filter(|&&t| t == 1).count(), 16);
        let pred: Vec<u8> = truth.iter().map(|&t| 1 - t).collect();
        let m = EdgeMetrics::compute(&EdgeView::new(&pred, &truth, 1, 12, 2)).unwrap();
        let f = &m.fixed.pooled;
        assert_eq!(f.f1, Some(0.0));
        assert_eq!(f.accuracy, Some(0.0));
        assert_eq!((f.tp, f.fp, f.fn_, f.tn), (0, 116, 16, 0));
        let p = &m.best_permutation;
        assert_eq!(p.permutation, vec![1, 0]);
        assert_eq!(p.pooled.f1, Some(1.0));
        assert_eq!(p.pooled.accuracy, Some(1.0));
        assert_eq!(p.per_sample[0].f1, Some(1.0));
        assert_eq!(m.fixed.sample_mean.f1, Some(0.0));
        assert_eq!(p.sample_mean.f1, Some(1.0));
    }

    /// A 3-finger sample (4th finger masked) with swapped labels: masked edges do not count.
    #[test]
    fn swapped_with_padded_finger() {
        let adj = hand_adjacency(3);
        let truth = matrix_to_edges(&adj, 1, 12).unwrap();
        let pred: Vec<u8> = truth.iter().map(|&t| 1 - t).collect();
        let mask: Vec<bool> = (0..12).map(|n| n < 9).collect();
        let v = EdgeView::new(&pred, &truth, 1, 12, 2).with_mask(&mask);
        let m = EdgeMetrics::compute(&v).unwrap();
        assert_eq!(m.fixed.pooled.edges, 72); // 9·8
        assert_eq!(m.fixed.pooled.fn_, 12);
        assert_eq!(m.fixed.pooled.fp, 60);
        assert_eq!(m.best_permutation.pooled.f1, Some(1.0));
    }

    /// K = 3: presence = type ≠ 0, multi-class accuracy needs the exact type.
    #[test]
    fn three_types_hand_computed() {
        // N = 3, E = 6.
        let truth = [1u8, 0, 2, 1, 0, 2];
        let pred = [2u8, 0, 2, 0, 1, 2];
        let s = fixed_label_scores(&EdgeView::new(&pred, &truth, 1, 3, 3))
            .unwrap()
            .pooled;
        // correct: e1 (0=0), e2 (2=2), e5 (2=2) → 3/6.
        assert_eq!(s.accuracy, Some(0.5));
        // presence: TP e0,e2,e5 = 3; FN e3 = 1; FP e4 = 1; TN e1 = 1.
        assert_eq!((s.tp, s.fp, s.fn_, s.tn), (3, 1, 1, 1));
        assert_eq!(s.presence_accuracy, Some(4.0 / 6.0));
        assert_eq!(s.f1, Some(0.75));
    }

    /// K = 3 with a cyclic relabelling is recovered exactly by the 3! search.
    #[test]
    fn three_types_cyclic_relabelling() {
        let truth = [1u8, 0, 2, 1, 0, 2, 0, 0, 1, 2, 2, 0];
        // The model calls type t by (t + 1) mod 3.
        let pred: Vec<u8> = truth.iter().map(|&t| (t + 1) % 3).collect();
        let m = EdgeMetrics::compute(&EdgeView::new(&pred, &truth, 2, 3, 3)).unwrap();
        assert_eq!(m.fixed.pooled.accuracy, Some(0.0));
        // predicted p means true (p + 2) mod 3.
        assert_eq!(m.best_permutation.permutation, vec![2, 0, 1]);
        assert_eq!(m.best_permutation.pooled.accuracy, Some(1.0));
        assert_eq!(m.best_permutation.pooled.f1, Some(1.0));
    }

    #[test]
    fn undefined_ratios_are_none() {
        // No true and no predicted edge: precision, recall, F1 undefined; accuracy 1.
        let z = [0u8; 6];
        let s = fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 2))
            .unwrap()
            .pooled;
        assert_eq!(s.accuracy, Some(1.0));
        assert_eq!((s.precision, s.recall, s.f1), (None, None, None));
        // Every node masked: no edge at all.
        let mask = [false; 3];
        let s = fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 2).with_mask(&mask))
            .unwrap()
            .pooled;
        assert_eq!(s.edges, 0);
        assert_eq!(s.accuracy, None);
        // Predicting nothing on a graph with edges: precision undefined, F1 = 0.
        let t = [1u8, 0, 0, 0, 0, 0];
        let s = fixed_label_scores(&EdgeView::new(&z, &t, 1, 3, 2))
            .unwrap()
            .pooled;
        assert_eq!(s.precision, None);
        assert_eq!(s.recall, Some(0.0));
        assert_eq!(s.f1, Some(0.0));
    }

    #[test]
    fn pooled_versus_sample_mean() {
        // Sample 0 perfect with 1 true edge; sample 1: 1 true edge missed, 1 false edge.
        let truth = [1u8, 0, 0, 0, 0, 0, /* */ 1, 0, 0, 0, 0, 0];
        let pred = [1u8, 0, 0, 0, 0, 0, /* */ 0, 1, 0, 0, 0, 0];
        let s = fixed_label_scores(&EdgeView::new(&pred, &truth, 2, 3, 2)).unwrap();
        assert_eq!(s.per_sample[0].f1, Some(1.0));
        assert_eq!(s.per_sample[1].f1, Some(0.0));
        assert_eq!(s.sample_mean.f1, Some(0.5));
        // pooled: TP 1, FP 1, FN 1 → 2/4.
        assert_eq!(s.pooled.f1, Some(0.5));
        assert_eq!(s.pooled.precision, Some(0.5));
        assert_eq!(s.sample_mean.precision, Some(0.5));
        assert_eq!(s.pooled.accuracy, Some(10.0 / 12.0));
    }

    #[test]
    fn invalid_edge_inputs() {
        let z = [0u8; 6];
        let bad = [0u8, 0, 2, 0, 0, 0];
        assert!(matches!(
            fixed_label_scores(&EdgeView::new(&bad, &z, 1, 3, 2)),
            Err(MetricsError::LabelOutOfRange {
                field: "pred",
                index: 2,
                label: 2,
                num_types: 2
            })
        ));
        assert!(matches!(
            fixed_label_scores(&EdgeView::new(&z, &z[..5], 1, 3, 2)),
            Err(MetricsError::LengthMismatch { field: "truth", .. })
        ));
        assert!(matches!(
            fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 1)),
            Err(MetricsError::DimensionTooSmall {
                name: "num_types",
                ..
            })
        ));
        let mask = [true; 2];
        assert!(matches!(
            fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 2).with_mask(&mask)),
            Err(MetricsError::LengthMismatch {
                field: "node_mask",
                ..
            })
        ));
        assert!(matches!(
            EdgeMetrics::compute(&EdgeView::new(&z, &z, 1, 3, 9)),
            Err(MetricsError::TooManyEdgeTypes { .. })
        ));
        assert!(fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 9)).is_ok());
        // A single node has no edge, so any batch passed the length check (a batch of
        // usize::MAX then overflowed an allocation): refused. So is a K whose per-sample
        // K × K matrices would not fit (10^5 asked for 80 GB each).
        let none: [u8; 0] = [];
        assert!(matches!(
            EdgeMetrics::compute(&EdgeView::new(&none, &none, usize::MAX, 1, 2)),
            Err(MetricsError::DimensionTooSmall {
                name: "nodes",
                min: 2,
                found: 1
            })
        ));
        assert!(matches!(
            edges_to_matrix::<u8>(&[], usize::MAX, 1, 0),
            Err(MetricsError::DimensionTooSmall { name: "nodes", .. })
        ));
        assert_eq!(num_edges(usize::MAX), usize::MAX);
        assert!(matches!(
            fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, 100_000)),
            Err(MetricsError::TooManyEdgeTypes {
                num_types: 100_000,
                max: MAX_EDGE_TYPES
            })
        ));
        assert!(fixed_label_scores(&EdgeView::new(&z, &z, 1, 3, MAX_EDGE_TYPES)).is_ok());
    }

    /// Counts read from JSON near `u64::MAX` overflowed the merge, the total and `2·TP`
    /// (a panic in debug, wrapped scores in release): refused, and the scores saturate.
    #[test]
    fn counts_near_the_u64_limit_are_refused() {
        let big = Confusion {
            num_types: 2,
            counts: vec![0, 0, 0, u64::MAX],
        };
        assert!(matches!(
            big.validate(),
            Err(MetricsError::InvalidParameter {
                name: "confusion counts",
                ..
            })
        ));
        assert!(EdgeMetrics::from_confusions(std::slice::from_ref(&big), 2).is_err());
        assert_eq!(big.scores().f1, Some(1.0));
        let half = Confusion {
            num_types: 2,
            counts: vec![0, 0, 0, u64::MAX / 4 + 1],
        };
        half.validate().unwrap();
        let mut sum = half.clone();
        sum.merge(&half).unwrap_err();
        assert_eq!(sum, half, "a refused merge changes nothing");
        let wide = Confusion {
            num_types: MAX_EDGE_TYPES + 1,
            counts: Vec::new(),
        };
        assert!(matches!(
            wide.validate(),
            Err(MetricsError::TooManyEdgeTypes { .. })
        ));
        assert!(Confusion::new(100_000).counts.is_empty());
    }

    #[test]
    fn batches_pool_like_one_view() {
        let truth = [1u8, 0, 0, 1, 0, 0, /* */ 1, 1, 0, 0, 0, 1];
        let pred = [0u8, 1, 1, 0, 1, 1, /* */ 0, 0, 1, 1, 1, 1];
        let whole = EdgeMetrics::compute(&EdgeView::new(&pred, &truth, 2, 3, 2)).unwrap();
        let mut parts = EdgeView::new(&pred[..6], &truth[..6], 1, 3, 2)
            .confusions()
            .unwrap();
        parts.extend(
            EdgeView::new(&pred[6..], &truth[6..], 1, 3, 2)
                .confusions()
                .unwrap(),
        );
        assert_eq!(EdgeMetrics::from_confusions(&parts, 2).unwrap(), whole);
        assert!(matches!(
            EdgeMetrics::from_confusions(&parts, 3),
            Err(MetricsError::Mismatch {
                what: "num_types",
                expected: 3,
                found: 2
            })
        ));
    }

    #[test]
    fn next_permutation_enumerates_k_factorial() {
        for k in 0..=5usize {
            let mut v: Vec<usize> = (0..k).collect();
            let mut seen = vec![v.clone()];
            while next_permutation(&mut v) {
                assert!(v > *seen.last().unwrap());
                seen.push(v.clone());
            }
            let fact: usize = (1..=k).product();
            assert_eq!(seen.len(), fact.max(1));
        }
    }
}
