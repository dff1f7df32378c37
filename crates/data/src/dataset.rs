//! The data model: [`Dataset`], its shape [`Dims`], state [`Quantity`]s and per-sample
//! [`SampleMeta`], with validation on construction.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::normalise::Normalisation;

/// The shape of a data set: S samples, T frames, N nodes, Ds state dims, F action dims.
///
/// Buffers are flat, row-major (C order):
/// - state `[S, T, N, Ds]`: index `((s·T + t)·N + n)·Ds + d`;
/// - actions `[S, T, F]`: index `(s·T + t)·F + f` (`F = 0`: no actions);
/// - edges `[S, N, N]`: index `(s·N + i)·N + j`;
/// - mask `[S, N]`: index `s·N + n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Dims {
    /// Number of samples (trajectories), S.
    pub samples: usize,
    /// Frames per sample, T.
    pub frames: usize,
    /// Nodes per sample, N (absent nodes included, see the mask).
    pub nodes: usize,
    /// State features per node, Ds (what models predict).
    pub state_dims: usize,
    /// Action features per frame, F (known inputs, never predicted); 0 if there are none.
    pub action_dims: usize,
}

impl Dims {
    /// Length of the state buffer, `S·T·N·Ds`.
    pub fn state_len(&self) -> usize {
        self.samples * self.frames * self.nodes * self.state_dims
    }
    /// Length of the actions buffer, `S·T·F`.
    pub fn actions_len(&self) -> usize {
        self.samples * self.frames * self.action_dims
    }
    /// Length of the edges buffer, `S·N·N`.
    pub fn edges_len(&self) -> usize {
        self.samples * self.nodes * self.nodes
    }
    /// Length of the mask buffer, `S·N`.
    pub fn mask_len(&self) -> usize {
        self.samples * self.nodes
    }
    /// Values per sample in the state buffer, `T·N·Ds`.
    pub fn state_per_sample(&self) -> usize {
        self.frames * self.nodes * self.state_dims
    }
    /// Values per frame in the state buffer, `N·Ds`.
    pub fn state_per_frame(&self) -> usize {
        self.nodes * self.state_dims
    }
    /// Values per sample in the actions buffer, `T·F`.
    pub fn actions_per_sample(&self) -> usize {
        self.frames * self.action_dims
    }
    /// Checks that every buffer of this shape is addressable (its length, in 4-byte values,
    /// neither overflows nor exceeds `isize::MAX` bytes), so that the `*_len` products above
    /// cannot wrap, and that a data set of this shape fits in the machine's memory at all
    /// ([`memory::total_mib`](crate::memory::total_mib): RAM + swap, or the cgroup's or the
    /// address-space limit; not checked where unknown) — a failed allocation would abort the process. Call it before
    /// allocating for a shape that came from a user or a file.
    ///
    /// # Errors
    /// [`DataError::InvalidArgument`] on field `dims`, with the shape.
    pub fn check_buffers(&self) -> Result<()> {
        self.check_addressable()?;
        let (need, have) = (self.bytes() / (1 << 20), crate::memory::total_mib());
        if let Some(have) = have
            && need > have
        {
            return Err(DataError::InvalidArgument {
                field: "dims",
                expected: format!(
                    "a data set that fits in this machine's {have} MiB (RAM + swap, or the \
                     cgroup's or `ulimit -v` limit); this one needs {need} MiB"
                ),
                found: self.describe(),
            });
        }
        Ok(())
    }

    /// Bytes of a data set of this shape (of one sample if it has none: what code sized by a
    /// sample's shape allocates): `f32` state and actions, `u8` edges and a `bool` mask per
    /// node. Saturates; call after [`Dims::check_addressable`].
    fn bytes(&self) -> u64 {
        let s = self.samples.max(1) as u64;
        let per_sample = [
            4 * self.state_len_per_sample(),
            4 * (self.frames as u64) * (self.action_dims as u64),
            (self.nodes as u64) * (self.nodes as u64) + self.nodes as u64,
        ];
        per_sample
            .iter()
            .fold(0u64, |acc, &b| acc.saturating_add(b))
            .saturating_mul(s)
    }

    fn state_len_per_sample(&self) -> u64 {
        (self.frames as u64)
            .saturating_mul(self.nodes as u64)
            .saturating_mul(self.state_dims as u64)
    }

    /// The addressability part of [`Dims::check_buffers`].
    fn check_addressable(&self) -> Result<()> {
        // At least one sample, so that the per-sample products are checked too.
        let samples = self.samples.max(1);
        let too_big = [
            [samples, self.frames, self.nodes, self.state_dims],
            [samples, self.frames, self.action_dims, 1],
            [samples, self.nodes, self.nodes, 1],
        ]
        .iter()
        .any(|f| {
            f.iter()
                .try_fold(1usize, |acc, &x| acc.checked_mul(x))
                .is_none_or(|n| n > isize::MAX as usize / 4)
        });
        if too_big {
            return Err(DataError::InvalidArgument {
                field: "dims",
                expected: "buffer sizes that fit in memory".into(),
                found: self.describe(),
            });
        }
        Ok(())
    }

    /// The shape spelled out, for messages.
    pub fn describe(&self) -> String {
        format!(
            "S={}, T={}, N={}, Ds={}, F={}",
            self.samples, self.frames, self.nodes, self.state_dims, self.action_dims
        )
    }
}

/// A named group of consecutive state dimensions, e.g. 3-D `position` in `mm`, or 2-D
/// `velocity`. Normalisation fits one scalar range per quantity (as NRI does for its positions
/// and velocities).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Quantity {
    /// Name (`position`, `velocity`, …).
    pub name: String,
    /// Number of consecutive state dimensions it covers.
    pub dims: usize,
    /// Unit of the original values (`mm`, or empty if unknown/dimensionless).
    pub unit: String,
}

impl Quantity {
    /// A quantity of `dims` dimensions.
    pub fn new(name: impl Into<String>, dims: usize, unit: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            dims,
            unit: unit.into(),
        }
    }
}

/// Per-sample metadata: where the trajectory came from.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SampleMeta {
    /// Gripper configuration (e.g. `4f-c07`), or the benchmark name (`springs5`).
    pub configuration: String,
    /// Material (e.g. `silicone-a`), empty if not applicable.
    pub material: String,
    /// Motion kind (e.g. `grasp`, `sine`), empty if not applicable.
    pub motion: String,
    /// The seed of the stream that generated the sample, if generated.
    pub seed: Option<u64>,
    /// Anything else, as ordered key/value strings.
    pub extra: BTreeMap<String, String>,
}

/// Whether the values of a data set are in original units or normalised to [−1, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Units {
    /// As recorded/simulated (e.g. mm).
    #[default]
    Original,
    /// Mapped by the attached [`Normalisation`].
    Normalised,
}

impl Units {
    /// `"original"` or `"normalised"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Units::Original => "original",
            Units::Normalised => "normalised",
        }
    }
}

/// The parts of a [`Dataset`], with public fields: fill them in and call
/// [`Dataset::from_parts`], which validates everything.
///
/// Optional parts have short-hands: empty `quantities` means one quantity `state` covering all
/// state dims; `mask: None` means every node is present; empty `meta` means default metadata for
/// every sample; `edges: None` means no ground-truth graph is known.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DatasetParts {
    /// The shape.
    pub dims: Dims,
    /// The state quantities, in order; their dims must add up to `dims.state_dims`.
    pub quantities: Vec<Quantity>,
    /// State `[S, T, N, Ds]`.
    pub state: Vec<f32>,
    /// Actions `[S, T, F]`; the action of frame t drives the step t → t+1. Empty if F = 0.
    pub actions: Vec<f32>,
    /// Ground-truth edges `[S, N, N]` (0 = no edge, k > 0 = edge type k), NRI convention:
    /// `edges[s][i][j]` labels the directed edge with receiver i and sender j.
    pub edges: Option<Vec<u8>>,
    /// Node mask `[S, N]`, `true` = present.
    pub mask: Option<Vec<bool>>,
    /// One metadata record per sample.
    pub meta: Vec<SampleMeta>,
    /// Normalisation statistics (fitted on the training set) carried with the data.
    pub normalisation: Option<Normalisation>,
    /// Units of `state` and `actions`.
    pub units: Units,
}

/// A validated data set of trajectories. See the crate documentation for the data model.
///
/// Invariants (checked by [`Dataset::from_parts`] and on load): buffer lengths match [`Dims`];
/// `frames`, `nodes`, `state_dims` ≥ 1; all state and action values finite; absent nodes
/// hold 0 in every frame and dim; edges have a zero diagonal and never touch an absent node; the attached normalisation (if any) matches the
/// quantities and actions.
///
/// Serde (de)serialisation goes through the same checks: deserialising an invalid data set
/// fails.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    dims: Dims,
    quantities: Vec<Quantity>,
    state: Vec<f32>,
    actions: Vec<f32>,
    edges: Option<Vec<u8>>,
    mask: Vec<bool>,
    meta: Vec<SampleMeta>,
    normalisation: Option<Normalisation>,
    units: Units,
}

fn check_len(field: &'static str, found: usize, expected: usize, shape: String) -> Result<()> {
    if found == expected {
        Ok(())
    } else {
        Err(DataError::LengthMismatch {
            field,
            expected,
            found,
            shape,
        })
    }
}

impl Dataset {
    /// A data set with state only (no actions, no edges, all nodes present, default metadata).
    pub fn new(dims: Dims, state: Vec<f32>) -> Result<Self> {
        Self::from_parts(DatasetParts {
            dims,
            state,
            ..DatasetParts::default()
        })
    }

    /// Builds and validates a data set from its parts.
    pub fn from_parts(parts: DatasetParts) -> Result<Self> {
        let DatasetParts {
            dims,
            quantities,
            state,
            actions,
            edges,
            mask,
            meta,
            normalisation,
            units,
        } = parts;
        for (field, v) in [
            ("frames", dims.frames),
            ("nodes", dims.nodes),
            ("state_dims", dims.state_dims),
        ] {
            if v == 0 {
                return Err(DataError::ZeroDimension { field });
            }
        }
        // Reject shapes whose buffer sizes overflow (e.g. from a crafted file) before any
        // length arithmetic below.
        dims.check_buffers()?;
        let quantities = if quantities.is_empty() {
            vec![Quantity::new("state", dims.state_dims, "")]
        } else {
            quantities
        };
        // Checked: a crafted file's dims must not wrap around to the right total.
        let qsum = quantities
            .iter()
            .try_fold(0usize, |acc, q| acc.checked_add(q.dims))
            .unwrap_or(usize::MAX);
        if qsum != dims.state_dims || quantities.iter().any(|q| q.dims == 0) {
            return Err(DataError::QuantityDims {
                quantities: describe_quantities(&quantities),
                expected: dims.state_dims,
                found: qsum,
            });
        }
        check_len(
            "state",
            state.len(),
            dims.state_len(),
            format!(
                "[S={}, T={}, N={}, Ds={}]",
                dims.samples, dims.frames, dims.nodes, dims.state_dims
            ),
        )?;
        check_len(
            "actions",
            actions.len(),
            dims.actions_len(),
            format!(
                "[S={}, T={}, F={}]",
                dims.samples, dims.frames, dims.action_dims
            ),
        )?;
        if let Some(e) = &edges {
            check_len(
                "edges",
                e.len(),
                dims.edges_len(),
                format!("[S={}, N={}, N={}]", dims.samples, dims.nodes, dims.nodes),
            )?;
        }
        let mask = match mask {
            Some(m) => {
                check_len(
                    "mask",
                    m.len(),
                    dims.mask_len(),
                    format!("[S={}, N={}]", dims.samples, dims.nodes),
                )?;
                m
            }
            None => vec![true; dims.mask_len()],
        };
        let meta = if meta.is_empty() {
            vec![SampleMeta::default(); dims.samples]
        } else {
            check_len(
                "meta",
                meta.len(),
                dims.samples,
                format!("[S={}]", dims.samples),
            )?;
            meta
        };
        let ds = Dataset {
            dims,
            quantities,
            state,
            actions,
            edges,
            mask,
            meta,
            normalisation: None,
            units,
        };
        ds.check_values()?;
        let mut ds = ds;
        ds.set_normalisation(normalisation)?;
        Ok(ds)
    }

    /// Re-runs every validation check (used after loading and in tests).
    pub fn validate(&self) -> Result<()> {
        Self::from_parts(self.clone().into_parts()).map(|_| ())
    }

    fn check_values(&self) -> Result<()> {
        let d = self.dims;
        if let Some(i) = self.state.iter().position(|v| !v.is_finite()) {
            let dim = i % d.state_dims;
            let node = (i / d.state_dims) % d.nodes;
            let frame = (i / d.state_per_frame()) % d.frames;
            let sample = i / d.state_per_sample();
            return Err(DataError::NonFinite {
                field: "state",
                sample,
                frame,
                node: Some(node),
                dim,
                value: self.state[i],
            });
        }
        if let Some(i) = self.actions.iter().position(|v| !v.is_finite()) {
            let dim = i % d.action_dims;
            let frame = (i / d.action_dims) % d.frames;
            let sample = i / d.actions_per_sample();
            return Err(DataError::NonFinite {
                field: "actions",
                sample,
                frame,
                node: None,
                dim,
                value: self.actions[i],
            });
        }
        if let Some(edges) = &self.edges {
            let n = d.nodes;
            for s in 0..d.samples {
                let e = &edges[s * n * n..(s + 1) * n * n];
                let m = &self.mask[s * n..(s + 1) * n];
                for i in 0..n {
                    if e[i * n + i] != 0 {
                        return Err(DataError::EdgeDiagonal {
                            sample: s,
                            node: i,
                            value: e[i * n + i],
                        });
                    }
                    for j in 0..n {
                        let v = e[i * n + j];
                        if v != 0 && (!m[i] || !m[j]) {
                            return Err(DataError::EdgeTouchesAbsentNode {
                                sample: s,
                                row: i,
                                col: j,
                                value: v,
                                absent: if m[i] { j } else { i },
                            });
                        }
                    }
                }
            }
        }
        // Absent nodes hold zeros (documented; a caller's or a file's non-zero values there
        // reached the models as if the node were present).
        if self.mask.iter().any(|&m| !m) {
            let per_node = d.state_dims;
            for (c, chunk) in self.state.chunks_exact(per_node).enumerate() {
                let node = c % d.nodes;
                let frame = (c / d.nodes) % d.frames;
                let sample = c / (d.nodes * d.frames);
                if !self.mask[sample * d.nodes + node]
                    && let Some(dim) = chunk.iter().position(|&v| v != 0.0)
                {
                    return Err(DataError::AbsentNodeValue {
                        sample,
                        frame,
                        node,
                        dim,
                        value: chunk[dim],
                    });
                }
            }
        }
        Ok(())
    }

    /// Takes the data set apart (the inverse of [`Dataset::from_parts`]).
    pub fn into_parts(self) -> DatasetParts {
        DatasetParts {
            dims: self.dims,
            quantities: self.quantities,
            state: self.state,
            actions: self.actions,
            edges: self.edges,
            mask: Some(self.mask),
            meta: self.meta,
            normalisation: self.normalisation,
            units: self.units,
        }
    }

    /// The shape.
    pub fn dims(&self) -> Dims {
        self.dims
    }
    /// Number of samples, S.
    pub fn samples(&self) -> usize {
        self.dims.samples
    }
    /// The state quantities (their dims add up to `Ds`).
    pub fn quantities(&self) -> &[Quantity] {
        &self.quantities
    }
    /// The whole state buffer `[S, T, N, Ds]`.
    pub fn state(&self) -> &[f32] {
        &self.state
    }
    /// The whole actions buffer `[S, T, F]` (empty if F = 0).
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }
    /// Whether the data set has actions (F > 0).
    pub fn has_actions(&self) -> bool {
        self.dims.action_dims > 0
    }
    /// The ground-truth edges `[S, N, N]`, if known.
    pub fn edges(&self) -> Option<&[u8]> {
        self.edges.as_deref()
    }
    /// The node mask `[S, N]` (`true` = present).
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
    /// Per-sample metadata.
    pub fn meta(&self) -> &[SampleMeta] {
        &self.meta
    }
    /// The attached normalisation, if any.
    pub fn normalisation(&self) -> Option<&Normalisation> {
        self.normalisation.as_ref()
    }
    /// The units the values are in.
    pub fn units(&self) -> Units {
        self.units
    }

    /// State of sample `s`, `[T, N, Ds]`. Panics if `s` is out of range (programmer error).
    pub fn sample_state(&self, s: usize) -> &[f32] {
        let k = self.dims.state_per_sample();
        &self.state[s * k..(s + 1) * k]
    }
    /// Actions of sample `s`, `[T, F]` (empty if F = 0).
    ///
    /// # Panics
    /// If `s` is not a sample index (`s >= samples`).
    pub fn sample_actions(&self, s: usize) -> &[f32] {
        let k = self.dims.actions_per_sample();
        &self.actions[s * k..(s + 1) * k]
    }
    /// Edges of sample `s`, `[N, N]`, if known.
    ///
    /// # Panics
    /// If `s` is not a sample index (`s >= samples`).
    pub fn sample_edges(&self, s: usize) -> Option<&[u8]> {
        let k = self.dims.nodes * self.dims.nodes;
        self.edges.as_ref().map(|e| &e[s * k..(s + 1) * k])
    }
    /// Mask of sample `s`, `[N]`.
    ///
    /// # Panics
    /// If `s` is not a sample index (`s >= samples`).
    pub fn sample_mask(&self, s: usize) -> &[bool] {
        let n = self.dims.nodes;
        &self.mask[s * n..(s + 1) * n]
    }
    /// State of node `n` at frame `t` of sample `s`, `[Ds]`.
    ///
    /// # Panics
    /// If `s`, `t` or `n` is out of range, like slice indexing (an out-of-range frame or node
    /// used to return another frame's or sample's values).
    pub fn state_at(&self, s: usize, t: usize, n: usize) -> &[f32] {
        let d = self.dims;
        assert!(
            s < d.samples && t < d.frames && n < d.nodes,
            "state_at({s}, {t}, {n}) out of range for {}",
            d.describe()
        );
        let i = ((s * d.frames + t) * d.nodes + n) * d.state_dims;
        &self.state[i..i + d.state_dims]
    }
    /// Action of frame `t` of sample `s`, `[F]`: it drives the step t → t+1.
    ///
    /// # Panics
    /// If `s` or `t` is out of range, like slice indexing.
    pub fn action_at(&self, s: usize, t: usize) -> &[f32] {
        let d = self.dims;
        assert!(
            s < d.samples && t < d.frames,
            "action_at({s}, {t}) out of range for {}",
            d.describe()
        );
        let i = (s * d.frames + t) * d.action_dims;
        &self.actions[i..i + d.action_dims]
    }

    /// Attaches (or removes) normalisation statistics. They must match the quantities and the
    /// presence of actions. A data set in normalised units keeps the statistics its values
    /// were normalised with: other ones are refused (they would reinterpret the values, and
    /// [`Dataset::to_original`] would map them back with the wrong ranges) — convert it to
    /// original units first.
    ///
    /// # Errors
    /// [`DataError::NormalisationMismatch`] as above, or for statistics of other quantities.
    pub fn set_normalisation(&mut self, normalisation: Option<Normalisation>) -> Result<()> {
        if let Some(n) = &normalisation {
            n.check_matches(&self.quantities, self.dims.action_dims)?;
        }
        if self.units == Units::Normalised
            && let (Some(old), Some(new)) = (&self.normalisation, &normalisation)
            && old != new
        {
            return Err(DataError::NormalisationMismatch {
                reason: "the data set is in normalised units with other statistics: convert it \
                         to original units (to_original) before attaching new ones"
                    .into(),
            });
        }
        if normalisation.is_none() && self.units == Units::Normalised {
            return Err(DataError::NormalisationMismatch {
                reason: "a data set in normalised units must carry its normalisation".into(),
            });
        }
        self.normalisation = normalisation;
        Ok(())
    }

    /// Replaces the metadata (one record per sample).
    pub fn set_meta(&mut self, meta: Vec<SampleMeta>) -> Result<()> {
        check_len(
            "meta",
            meta.len(),
            self.dims.samples,
            format!("[S={}]", self.dims.samples),
        )?;
        self.meta = meta;
        Ok(())
    }

    /// Number of directed edges (non-zero entries) of sample `s`, if edges are known.
    ///
    /// # Panics
    /// If `s` is not a sample index (`s >= samples`).
    pub fn edge_count(&self, s: usize) -> Option<usize> {
        self.sample_edges(s)
            .map(|e| e.iter().filter(|&&v| v != 0).count())
    }

    /// Number of present nodes of sample `s`.
    ///
    /// # Panics
    /// If `s` is not a sample index (`s >= samples`).
    pub fn present_nodes(&self, s: usize) -> usize {
        self.sample_mask(s).iter().filter(|&&m| m).count()
    }

    /// A new data set with the samples `indices` (in that order, repeats allowed).
    pub fn select(&self, indices: &[usize]) -> Result<Dataset> {
        let d = self.dims;
        // Indices and the selection's size first: the buffers are reserved for it at once
        // (10^5 copies of a large sample aborted on a failed allocation).
        if let Some(&s) = indices.iter().find(|&&s| s >= d.samples) {
            return Err(DataError::IndexOutOfRange {
                field: "sample",
                index: s,
                len: d.samples,
            });
        }
        Dims {
            samples: indices.len(),
            ..d
        }
        .check_buffers()?;
        let mut parts = DatasetParts {
            dims: Dims {
                samples: indices.len(),
                ..d
            },
            quantities: self.quantities.clone(),
            state: Vec::with_capacity(indices.len() * d.state_per_sample()),
            actions: Vec::with_capacity(indices.len() * d.actions_per_sample()),
            edges: self.edges.as_ref().map(|_| Vec::new()),
            mask: Some(Vec::with_capacity(indices.len() * d.nodes)),
            meta: Vec::with_capacity(indices.len()),
            normalisation: self.normalisation.clone(),
            units: self.units,
        };
        for &s in indices {
            parts.state.extend_from_slice(self.sample_state(s));
            parts.actions.extend_from_slice(self.sample_actions(s));
            if let (Some(dst), Some(src)) = (parts.edges.as_mut(), self.sample_edges(s)) {
                dst.extend_from_slice(src);
            }
            if let Some(m) = parts.mask.as_mut() {
                m.extend_from_slice(self.sample_mask(s));
            }
            parts.meta.push(self.meta[s].clone());
        }
        Dataset::from_parts(parts)
    }

    /// Concatenates data sets with the same frames, nodes, quantities, actions, units and
    /// normalisation (the first one's), e.g. the per-configuration parts of a simulated set.
    pub fn concat(sets: &[Dataset]) -> Result<Dataset> {
        let Some(first) = sets.first() else {
            return Err(DataError::InvalidArgument {
                field: "sets",
                expected: "at least one data set".into(),
                found: "none".into(),
            });
        };
        let d = first.dims;
        let mut parts = DatasetParts {
            dims: Dims { samples: 0, ..d },
            quantities: first.quantities.clone(),
            edges: first.edges.as_ref().map(|_| Vec::new()),
            mask: Some(Vec::new()),
            normalisation: first.normalisation.clone(),
            units: first.units,
            ..DatasetParts::default()
        };
        for (k, ds) in sets.iter().enumerate() {
            let e = ds.dims;
            if (e.frames, e.nodes, e.state_dims, e.action_dims)
                != (d.frames, d.nodes, d.state_dims, d.action_dims)
                || ds.quantities != first.quantities
                || ds.units != first.units
                || ds.edges.is_some() != first.edges.is_some()
                || ds.normalisation != first.normalisation
            {
                return Err(DataError::Incompatible {
                    reason: format!(
                        "set {k} ({}, {} edges, {} units) differs from set 0 ({}, {} edges, {} units) or in quantities/normalisation",
                        e.describe(),
                        if ds.edges.is_some() { "with" } else { "no" },
                        ds.units.as_str(),
                        d.describe(),
                        if first.edges.is_some() { "with" } else { "no" },
                        first.units.as_str(),
                    ),
                });
            }
            parts.dims.samples += e.samples;
            parts.state.extend_from_slice(&ds.state);
            parts.actions.extend_from_slice(&ds.actions);
            if let (Some(dst), Some(src)) = (parts.edges.as_mut(), ds.edges.as_ref()) {
                dst.extend_from_slice(src);
            }
            if let Some(m) = parts.mask.as_mut() {
                m.extend_from_slice(&ds.mask);
            }
            parts.meta.extend_from_slice(&ds.meta);
        }
        Dataset::from_parts(parts)
    }
}

/// `position(3, mm) + velocity(3)` — for messages.
pub fn describe_quantities(q: &[Quantity]) -> String {
    q.iter()
        .map(|q| {
            if q.unit.is_empty() {
                format!("{}({})", q.name, q.dims)
            } else {
                format!("{}({}, {})", q.name, q.dims, q.unit)
            }
        })
        .collect::<Vec<_>>()
        .join(" + ")
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn small() -> DatasetParts {
        let dims = Dims {
            samples: 2,
            frames: 3,
            nodes: 3,
            state_dims: 2,
            action_dims: 1,
        };
        DatasetParts {
            dims,
            state: (0..dims.state_len()).map(|i| i as f32).collect(),
            actions: (0..dims.actions_len()).map(|i| i as f32 * 0.5).collect(),
            edges: Some(vec![0, 1, 0, 1, 0, 0, 0, 0, 0, 0, 1, 1, 1, 0, 1, 1, 1, 0]),
            ..DatasetParts::default()
        }
    }

    #[test]
    fn valid_set_builds_and_indexes() {
        let ds = Dataset::from_parts(small()).unwrap();
        assert_eq!(ds.state_at(1, 2, 1), &[32.0, 33.0]);
        assert_eq!(ds.action_at(1, 1), &[2.0]);
        assert_eq!(ds.edge_count(0), Some(2));
        assert_eq!(ds.edge_count(1), Some(6));
        assert_eq!(ds.meta().len(), 2);
        assert_eq!(ds.quantities()[0].dims, 2);
        ds.validate().unwrap();
    }

    #[test]
    fn absurd_shapes_are_rejected_without_overflow() {
        let mut p = small();
        p.dims.samples = usize::MAX / 2;
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::InvalidArgument { field: "dims", .. })
        ));
    }

    #[test]
    fn shapes_beyond_the_machine_are_refused_before_allocating() {
        let small = Dims {
            samples: 300,
            frames: 100,
            nodes: 12,
            state_dims: 3,
            action_dims: 4,
        };
        assert!(small.check_buffers().is_ok());
        assert_eq!(
            small.bytes(),
            300 * (100 * 12 * 3 * 4 + 100 * 4 * 4 + 144 + 12)
        );
        // Addressable (2^40 samples of 252 values) but 280 TB: no machine running this holds
        // it. Without the check a simulator or generator would abort on the allocation.
        let huge = Dims {
            samples: 1 << 40,
            ..small
        };
        assert!(huge.check_addressable().is_ok());
        // No samples, but a sample shape of 2^30 state dims: per-sample code (statistics over
        // every dim, window starts) would still allocate for it.
        let empty_wide = Dims {
            samples: 0,
            state_dims: 1 << 30,
            ..small
        };
        assert!(empty_wide.bytes() >= (100 * 12 * 4) << 30);
        if let Some(have) = crate::memory::total_mib() {
            match huge.check_buffers() {
                Err(e @ DataError::InvalidArgument { field: "dims", .. }) => {
                    let msg = e.to_string();
                    assert!(msg.contains(&format!("{have} MiB")), "{msg}");
                }
                other => panic!("{other:?}"),
            }
            assert!(empty_wide.check_buffers().is_err());
        }
    }

    #[test]
    fn zero_dimension_is_rejected() {
        let mut p = small();
        p.dims.nodes = 0;
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::ZeroDimension { field: "nodes" })
        ));
    }

    #[test]
    fn length_mismatches_name_the_field() {
        let mut p = small();
        p.state.pop();
        match Dataset::from_parts(p) {
            Err(DataError::LengthMismatch {
                field: "state",
                expected: 36,
                found: 35,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let mut p = small();
        p.actions.push(0.0);
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::LengthMismatch {
                field: "actions",
                ..
            })
        ));
        let mut p = small();
        p.edges = Some(vec![0; 3]);
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::LengthMismatch { field: "edges", .. })
        ));
        let mut p = small();
        p.mask = Some(vec![true; 5]);
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::LengthMismatch { field: "mask", .. })
        ));
        let mut p = small();
        p.meta = vec![SampleMeta::default()];
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::LengthMismatch { field: "meta", .. })
        ));
    }

    #[test]
    fn quantities_must_cover_state() {
        let mut p = small();
        p.quantities = vec![Quantity::new("position", 1, "mm")];
        let err = Dataset::from_parts(p).unwrap_err();
        assert!(matches!(
            err,
            DataError::QuantityDims {
                expected: 2,
                found: 1,
                ..
            }
        ));
        assert!(err.to_string().contains("position(1, mm)"));
        // Dims that wrap around to the right total (a crafted file) are refused too.
        let mut p = small();
        p.quantities = vec![
            Quantity::new("position", usize::MAX, "mm"),
            Quantity::new("velocity", 3, "mm/s"),
        ];
        assert!(matches!(
            Dataset::from_parts(p),
            Err(DataError::QuantityDims { expected: 2, .. })
        ));
    }

    #[test]
    fn non_finite_values_are_located() {
        let mut p = small();
        // sample 1, frame 2, node 0, dim 1
        let i = ((3 + 2) * 3) * 2 + 1;
        p.state[i] = f32::NAN;
        match Dataset::from_parts(p) {
            Err(DataError::NonFinite {
                field: "state",
                sample: 1,
                frame: 2,
                node: Some(0),
                dim: 1,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        let mut p = small();
        p.actions[4] = f32::INFINITY;
        match Dataset::from_parts(p) {
            Err(
                e @ DataError::NonFinite {
                    field: "actions",
                    sample: 1,
                    frame: 1,
                    node: None,
                    dim: 0,
                    ..
                },
            ) => assert!(e.to_string().contains("sample 1, frame 1, dim 0")),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn edge_diagonal_is_rejected() {
        let mut p = small();
        if let Some(e) = p.edges.as_mut() {
            e[9 + 4] = 2; // sample 1, node 1
        }
        match Dataset::from_parts(p) {
            Err(DataError::EdgeDiagonal {
                sample: 1,
                node: 1,
                value: 2,
            }) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn edges_must_not_touch_absent_nodes() {
        let mut p = small();
        p.mask = Some(vec![true, true, true, true, true, false]);
        match Dataset::from_parts(p) {
            Err(DataError::EdgeTouchesAbsentNode {
                sample: 1,
                row: 0,
                col: 2,
                absent: 2,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // Without edges to it, and holding zeros, the absent node is fine.
        let mut p = small();
        p.mask = Some(vec![true, true, false, true, true, true]);
        let at = |t: usize, d: usize| (t * 3 + 2) * 2 + d; // sample 0, node 2
        for t in 0..3 {
            for d in 0..2 {
                p.state[at(t, d)] = 0.0;
            }
        }
        Dataset::from_parts(p.clone()).unwrap();
        // A non-zero value there is named (it reached the models as if the node were there).
        p.state[at(1, 1)] = -0.5;
        match Dataset::from_parts(p.clone()) {
            Err(
                e @ DataError::AbsentNodeValue {
                    sample: 0,
                    frame: 1,
                    node: 2,
                    dim: 1,
                    ..
                },
            ) => assert!(e.to_string().contains("-0.5"), "{e}"),
            other => panic!("{other:?}"),
        }
        p.state[at(1, 1)] = -0.0;
        Dataset::from_parts(p).unwrap();
    }

    #[test]
    fn select_and_concat() {
        let ds = Dataset::from_parts(small()).unwrap();
        let one = ds.select(&[1]).unwrap();
        assert_eq!(one.samples(), 1);
        assert_eq!(one.sample_state(0), ds.sample_state(1));
        assert_eq!(one.sample_edges(0), ds.sample_edges(1));
        let both = Dataset::concat(&[ds.select(&[0]).unwrap(), one]).unwrap();
        assert_eq!(both, ds);
        assert!(matches!(
            ds.select(&[2]),
            Err(DataError::IndexOutOfRange { index: 2, .. })
        ));
        // a selection far larger than memory is refused before its buffers are reserved
        let mut big = small();
        let per = 2_000_000 / big.dims.samples;
        big.dims.frames = per / (big.dims.nodes * big.dims.state_dims);
        big.state = vec![0.0; big.dims.state_len()];
        big.actions = vec![0.0; big.dims.actions_len()];
        let big = Dataset::from_parts(big).unwrap();
        // Only where the machine's memory is known (Linux): elsewhere nothing refuses it and
        // the reservation of ≈ 256 TB would abort the test process.
        if crate::memory::total_mib().is_some() {
            assert!(matches!(
                big.select(&vec![0; 1 << 26]),
                Err(DataError::InvalidArgument { field: "dims", .. })
            ));
        }
        assert!(matches!(
            big.select(&vec![7; 1 << 26]),
            Err(DataError::IndexOutOfRange { index: 7, .. })
        ));
        let mut p = small();
        p.edges = None;
        let other = Dataset::from_parts(p).unwrap();
        assert!(matches!(
            Dataset::concat(&[ds, other]),
            Err(DataError::Incompatible { .. })
        ));
    }
}
