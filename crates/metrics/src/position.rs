//! Trajectory-prediction metrics: per-step squared error, `MSE_k`, the cumulative MSE curve,
//! `MSE_dist` (thesis Eq. 6.2), in normalised units and in millimetres.
//!
//! # Notation
//!
//! A batch of `B` samples, `H` predicted steps, `N` nodes and `D` coordinates per node.
//! `p[b,t,n,d]` is the prediction and `y[b,t,n,d]` the ground truth for predicted step
//! `t = 1..=H` (stored at index `t − 1`), and `y[b,0,n,·]` is the **last context frame**, the
//! observed frame immediately before the first predicted frame. `V` is the set of valid
//! (unmasked) pairs `(b, n)`.
//!
//! * per-step MSE: `e_t = Σ_{(b,n)∈V} Σ_d (p[b,t,n,d] − y[b,t,n,d])² / (|V|·D)`
//!   — the mean over every valid coordinate of the batch (masked nodes contribute neither to
//!   the sum nor to the count);
//! * `MSE_k = (1/k) Σ_{t=1..k} e_t` — the mean over the **first k** predicted steps (the
//!   thesis' MSE_5, MSE_10, MSE_25), not the error at step k;
//! * error at step k: `e_k`;
//! * cumulative MSE: `C_k = Σ_{t=1..k} e_t` (thesis Fig. 6.3), so `MSE_k = C_k / k`.
//!
//! Because the mask is per sample and node (not per step), every step averages the same number
//! of values, so `MSE_k` is also the pooled mean over all valid values of the first k steps.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result, check_finite, check_len, check_min};

/// Default travel threshold for [`mse_dist`]: nodes whose path length over the window is at or
/// below this value (in the input's units, i.e. normalised units) are treated as "did not move"
/// and excluded. `1e-6` normalised units is far below any physical motion and above f32
/// round-off of a stationary coordinate.
pub const DEFAULT_MIN_TRAVEL: f64 = 1e-6;

/// A borrowed batch of predictions and ground truth, row-major `[B, H, N, D]`.
///
/// * `pred[((b·H + t)·N + n)·D + d]` is the prediction of coordinate `d` of node `n` at predicted
///   step `t + 1` of sample `b`; `target` has the same layout.
/// * `node_mask`, if given, is `[B, N]` with **`true` = the node is present and counted** and
///   `false` = the node is absent/padded (e.g. a missing finger) and ignored by every metric.
///   `None` counts every node.
#[derive(Debug, Clone, Copy)]
pub struct PredictionView<'a> {
    /// Predicted positions `[B, H, N, D]`.
    pub pred: &'a [f32],
    /// Ground-truth positions `[B, H, N, D]`.
    pub target: &'a [f32],
    /// Number of samples `B`.
    pub batch: usize,
    /// Number of predicted steps `H`.
    pub horizon: usize,
    /// Number of nodes `N`.
    pub nodes: usize,
    /// Coordinates per node `D` (3 for positions).
    pub dims: usize,
    /// Optional node mask `[B, N]`, `true` = present.
    pub node_mask: Option<&'a [bool]>,
}

impl<'a> PredictionView<'a> {
    /// A view without a node mask (every node counts).
    pub fn new(
        pred: &'a [f32],
        target: &'a [f32],
        batch: usize,
        horizon: usize,
        nodes: usize,
        dims: usize,
    ) -> Self {
        Self {
            pred,
            target,
            batch,
            horizon,
            nodes,
            dims,
            node_mask: None,
        }
    }

    /// The same view with a node mask `[B, N]` (`true` = present).
    pub fn with_mask(mut self, node_mask: &'a [bool]) -> Self {
        self.node_mask = Some(node_mask);
        self
    }

    fn shape(&self) -> [(&'static str, usize); 4] {
        [
            ("B", self.batch),
            ("H", self.horizon),
            ("N", self.nodes),
            ("D", self.dims),
        ]
    }

    /// Checks dimensions (all ≥ 1), slice lengths and finiteness of `pred` and `target` at
    /// valid nodes (a masked node's values are ignored, whatever they are). Every
    /// metric calls this first. (A batch whose nodes are all masked is valid input; a metric
    /// with nothing to average returns [`MetricsError::NoValidNodes`].)
    pub fn validate(&self) -> Result<()> {
        check_min("batch", self.batch, 1)?;
        check_min("horizon", self.horizon, 1)?;
        check_min("nodes", self.nodes, 1)?;
        check_min("dims", self.dims, 1)?;
        let shape = self.shape();
        check_len("pred", self.pred.len(), &shape)?;
        check_len("target", self.target.len(), &shape)?;
        if let Some(mask) = self.node_mask {
            check_len(
                "node_mask",
                mask.len(),
                &[("B", self.batch), ("N", self.nodes)],
            )?;
        }
        self.check_finite_at_valid("pred", self.pred, self.horizon)?;
        self.check_finite_at_valid("target", self.target, self.horizon)?;
        Ok(())
    }

    /// Fails on the first non-finite value of `data` (`[B, frames, N, D]`) at a valid node.
    /// Masked nodes are ignored everywhere, their values too: smg-data's `ForwardModel`
    /// contract requires finite predictions at present nodes only.
    fn check_finite_at_valid(
        &self,
        field: &'static str,
        data: &[f32],
        frames: usize,
    ) -> Result<()> {
        if self.node_mask.is_none() {
            return check_finite(field, data);
        }
        let d = self.dims;
        for (row, chunk) in data.chunks_exact(d).enumerate() {
            let (n, b) = (row % self.nodes, row / (self.nodes * frames));
            if self.is_valid(b, n)
                && let Some(k) = chunk.iter().position(|v| !v.is_finite())
            {
                return Err(MetricsError::NonFinite {
                    field,
                    index: row * d + k,
                    value: f64::from(chunk[k]),
                });
            }
        }
        Ok(())
    }

    /// Whether node `n` of sample `b` is counted. Assumes a validated view.
    pub fn is_valid(&self, b: usize, n: usize) -> bool {
        self.node_mask
            .is_none_or(|m| m.get(b * self.nodes + n).copied().unwrap_or(false))
    }

    /// Number of valid `(sample, node)` pairs `|V|`.
    pub fn valid_nodes(&self) -> usize {
        match self.node_mask {
            None => self.batch * self.nodes,
            Some(m) => m.iter().filter(|&&v| v).count(),
        }
    }

    /// Flat index of `[b, t, n, 0]` (`t` 0-based).
    fn at(&self, b: usize, t: usize, n: usize) -> usize {
        ((b * self.horizon + t) * self.nodes + n) * self.dims
    }
}

/// The unit a squared-error value is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorUnit {
    /// The units the model sees: min–max normalised to `[−1, 1]`.
    Normalised,
    /// Millimetres (squared millimetres for MSE values, millimetres for `MSE_dist`).
    Millimetre,
}

/// Conversion factor from normalised units to millimetres.
///
/// For min–max normalisation to `[−1, 1]` of a quantity with raw range `[min, max]` (in mm),
/// `x_norm = 2·(x − min)/(max − min) − 1`, so a normalised difference `e` is
/// `e · s` millimetres with `s = (max − min)/2`. Squared errors therefore scale by `s²` and
/// `MSE_dist` (squared error divided by a length) scales by `s`. This assumes one scalar range
/// shared by all coordinates, as NRI and smg-data normalise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawMmScale")]
pub struct MmScale {
    mm_per_unit: f64,
}

/// [`MmScale`] as read, before [`MmScale::from_mm_per_unit`]'s check.
#[derive(Deserialize)]
struct RawMmScale {
    mm_per_unit: f64,
}

impl TryFrom<RawMmScale> for MmScale {
    type Error = MetricsError;
    fn try_from(raw: RawMmScale) -> Result<Self> {
        Self::from_mm_per_unit(raw.mm_per_unit)
    }
}

impl MmScale {
    /// Scale for min–max normalisation to `[−1, 1]` of the raw range `[min, max]` mm:
    /// `s = (max − min)/2`. Fails unless both are finite and `max > min`.
    pub fn from_min_max(min: f64, max: f64) -> Result<Self> {
        if !(min.is_finite() && max.is_finite() && max > min) {
            return Err(MetricsError::InvalidParameter {
                name: "min/max",
                reason: format!("need finite min < max, found min = {min}, max = {max}"),
            });
        }
        Self::from_mm_per_unit((max - min) / 2.0)
    }

    /// Scale from an explicit factor `s` (mm per normalised unit). Fails unless `s > 0` and
    /// `s²` (the factor of squared errors) is a finite normal number — 10^200 made every
    /// squared error infinite (a zero error NaN), 10^−200 made every one 0.
    pub fn from_mm_per_unit(mm_per_unit: f64) -> Result<Self> {
        if !(mm_per_unit > 0.0 && (mm_per_unit * mm_per_unit).is_normal()) {
            return Err(MetricsError::InvalidParameter {
                name: "mm_per_unit",
                reason: format!(
                    "need a positive factor whose square is a finite normal number, found \
                     {mm_per_unit}"
                ),
            });
        }
        Ok(Self { mm_per_unit })
    }

    /// `s`, millimetres per normalised unit.
    pub fn mm_per_unit(&self) -> f64 {
        self.mm_per_unit
    }

    /// `s²`, the factor applied to squared errors.
    pub fn squared(&self) -> f64 {
        self.mm_per_unit * self.mm_per_unit
    }
}

/// Per-step mean squared error of a batch, `e_t` for `t = 1..=H`, and everything derived from it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepErrors {
    /// Unit of the values.
    pub unit: ErrorUnit,
    /// `e_t` at index `t − 1`: the mean over valid coordinates of the squared error at step `t`.
    pub per_step: Vec<f64>,
    /// Number of values averaged per step, `|V|·D`.
    pub count_per_step: usize,
}

/// Computes the per-step MSE `e_t` of `view` (normalised units, i.e. the units of the input).
///
/// `e_t = Σ_{(b,n)∈V} Σ_d (p[b,t,n,d] − y[b,t,n,d])² / (|V|·D)`, accumulated in `f64`.
/// Equivalent to one [`StepAccumulator::add`] followed by [`StepAccumulator::finish`].
pub fn step_errors(view: &PredictionView<'_>) -> Result<StepErrors> {
    let mut acc = StepAccumulator::new(view.horizon, view.dims);
    acc.add(view)?;
    acc.finish()
}

/// Accumulates per-step squared errors over several batches, so that a whole test set can be
/// scored batch by batch with exactly the result of one big [`PredictionView`] (sums and counts
/// are pooled, not per-batch means).
#[derive(Debug, Clone, PartialEq)]
pub struct StepAccumulator {
    horizon: usize,
    dims: usize,
    /// Allocated by the first [`StepAccumulator::add`], whose view backs the horizon with
    /// data (a caller's horizon alone, 2^40, asked for terabytes).
    sse: Vec<f64>,
    count: usize,
}

impl StepAccumulator {
    /// An empty accumulator for batches with `horizon` predicted steps and `dims` coordinates.
    pub fn new(horizon: usize, dims: usize) -> Self {
        Self {
            horizon,
            dims,
            sse: Vec::new(),
            count: 0,
        }
    }

    /// Adds the squared errors of every valid node of `view`.
    pub fn add(&mut self, view: &PredictionView<'_>) -> Result<()> {
        view.validate()?;
        check_same("horizon", self.horizon, view.horizon)?;
        check_same("dims", self.dims, view.dims)?;
        if self.sse.is_empty() {
            self.sse = vec![0.0; self.horizon];
        }
        let d = view.dims;
        for b in 0..view.batch {
            for n in 0..view.nodes {
                if !view.is_valid(b, n) {
                    continue;
                }
                for (t, acc) in self.sse.iter_mut().enumerate() {
                    let i = view.at(b, t, n);
                    *acc += squared_distance(&view.pred[i..i + d], &view.target[i..i + d]);
                }
            }
        }
        self.count += view.valid_nodes() * d;
        Ok(())
    }

    /// The per-step MSE of everything added; [`MetricsError::NoValidNodes`] if no valid node
    /// was added.
    pub fn finish(&self) -> Result<StepErrors> {
        if self.count == 0 {
            return Err(MetricsError::NoValidNodes);
        }
        let c = self.count as f64;
        Ok(StepErrors {
            unit: ErrorUnit::Normalised,
            per_step: self.sse.iter().map(|s| s / c).collect(),
            count_per_step: self.count,
        })
    }
}

fn check_same(what: &'static str, expected: usize, found: usize) -> Result<()> {
    if expected == found {
        Ok(())
    } else {
        Err(MetricsError::Mismatch {
            what,
            expected,
            found,
        })
    }
}

fn squared_distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let e = f64::from(x) - f64::from(y);
            e * e
        })
        .sum()
}

fn distance(a: &[f32], b: &[f32]) -> f64 {
    squared_distance(a, b).sqrt()
}

fn check_k(k: usize, horizon: usize) -> Result<()> {
    if (1..=horizon).contains(&k) {
        Ok(())
    } else {
        Err(MetricsError::StepOutOfRange { k, horizon })
    }
}

impl StepErrors {
    /// Number of predicted steps `H`.
    pub fn horizon(&self) -> usize {
        self.per_step.len()
    }

    /// Error at step `k` (1-based): `e_k`.
    pub fn error_at_step(&self, k: usize) -> Result<f64> {
        check_k(k, self.horizon())?;
        Ok(self.per_step[k - 1])
    }

    /// `MSE_k = (1/k) Σ_{t=1..k} e_t`, the mean over the first `k` predicted steps (1-based `k`).
    pub fn mse_k(&self, k: usize) -> Result<f64> {
        check_k(k, self.horizon())?;
        Ok(self.per_step[..k].iter().sum::<f64>() / k as f64)
    }

    /// The cumulative MSE curve `C_k = Σ_{t=1..k} e_t` for `k = 1..=H` (index `k − 1`).
    pub fn cumulative(&self) -> Vec<f64> {
        self.per_step
            .iter()
            .scan(0.0f64, |acc, &e| {
                *acc += e;
                Some(*acc)
            })
            .collect()
    }

    /// `MSE_k` for every `k = 1..=H` (index `k − 1`), i.e. `C_k / k`.
    pub fn mse_k_curve(&self) -> Vec<f64> {
        self.cumulative()
            .into_iter()
            .enumerate()
            .map(|(i, c)| c / (i + 1) as f64)
            .collect()
    }

    /// The same errors in squared millimetres: every value multiplied by `s²`.
    /// Fails with [`MetricsError::UnitMismatch`] unless `self` is in normalised units.
    pub fn to_mm(&self, scale: MmScale) -> Result<StepErrors> {
        expect_normalised(self.unit)?;
        let s2 = scale.squared();
        Ok(StepErrors {
            unit: ErrorUnit::Millimetre,
            per_step: self.per_step.iter().map(|e| e * s2).collect(),
            count_per_step: self.count_per_step,
        })
    }
}

fn expect_normalised(unit: ErrorUnit) -> Result<()> {
    if unit == ErrorUnit::Normalised {
        Ok(())
    } else {
        Err(MetricsError::UnitMismatch {
            expected: ErrorUnit::Normalised,
            found: unit,
        })
    }
}

/// `MSE_dist` (thesis Eq. 6.2) for every window length `k = 1..=H`.
///
/// # Definition (one definition, one reference frame)
///
/// For a valid node `(b, n)` and a window of the first `k` predicted steps:
///
/// * its MSE over the window: `m_{b,n}(k) = Σ_{t=1..k} Σ_{d<P} (p[b,t,n,d] − y[b,t,n,d])² / (k·P)`;
/// * the distance it actually travelled over the same window, as a path length starting at the
///   last context frame `y[b,0,n]`: `L_{b,n}(k) = Σ_{t=1..k} ‖y[b,t,n] − y[b,t−1,n]‖₂`;
/// * `MSE_dist(k) = (1/|M_k|) Σ_{(b,n)∈M_k} m_{b,n}(k) / L_{b,n}(k)` with
///   `M_k = {(b,n) ∈ V : L_{b,n}(k) > min_travel}`.
///
/// Eq. 6.2 writes the denominator as `Σ_{i=2..n} (X_{i,real} − X_{i−1,real})`; taken literally
/// the signed sum telescopes to the displacement `X_n − X_1` (which the thesis calls a different
/// metric), so it is read as the sum of Euclidean step lengths, i.e. the travelled distance.
/// `X_1` is the last context frame, so a window of `k` predicted steps has `k` step lengths and
/// `MSE_dist(1)` is defined. Nodes that did not move (`L ≤ min_travel`) are excluded from both
/// sum and count; if no node moved, the value is `None`.
///
/// Both the error and the travelled distance are taken over the node's *position*: its first `P`
/// state coordinates (`P ≤ D`). For the soft hand the whole state is the 3-D position
/// (`P = D = 3`); for a state such as NRI springs' `[position, velocity]` only the position has a
/// distance travelled, and mixing velocity errors into a ratio to a path length would give a
/// number with no unit. [`mse_dist`] takes every coordinate as position; [`mse_dist_over`] and
/// [`DistAccumulator::over_position`] take the first `P`.
///
/// Units: squared error over length, so in normalised units it converts to mm by the factor `s`
/// (not `s²`); see [`MmScale`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MseDist {
    /// Unit of the values (and of `min_travel`).
    pub unit: ErrorUnit,
    /// The travel threshold used, in `unit`.
    pub min_travel: f64,
    /// `MSE_dist(k)` at index `k − 1`; `None` when no valid node moved within the first `k` steps.
    pub per_k: Vec<Option<f64>>,
    /// `|M_k|` at index `k − 1`: valid nodes that moved more than `min_travel` and were averaged.
    pub included: Vec<usize>,
    /// Valid nodes excluded at index `k − 1` because they did not move (`|V| − |M_k|`).
    pub excluded: Vec<usize>,
}

/// Computes [`MseDist`] for `view`.
///
/// `last_context` holds the positions of the last context frame (the observed frame right before
/// the first predicted frame), row-major `[B, N, D]`. `min_travel` (≥ 0, finite, in the input's
/// units) is the path length at or below which a node counts as not having moved; use
/// [`DEFAULT_MIN_TRAVEL`] unless there is a reason not to. Equivalent to one
/// [`DistAccumulator::add`] followed by [`DistAccumulator::finish`]. Fails with
/// [`MetricsError::NoValidNodes`] if every node is masked.
pub fn mse_dist(
    view: &PredictionView<'_>,
    last_context: &[f32],
    min_travel: f64,
) -> Result<MseDist> {
    mse_dist_over(view, last_context, view.dims, min_travel)
}

/// [`mse_dist`] over the position only: the first `position_dims` of the `D` state coordinates
/// (both the squared error and the travelled distance; see [`MseDist`]). `last_context` is still
/// the whole `[B, N, D]` state. Fails with [`MetricsError::InvalidParameter`] unless
/// `1 ≤ position_dims ≤ D`.
pub fn mse_dist_over(
    view: &PredictionView<'_>,
    last_context: &[f32],
    position_dims: usize,
    min_travel: f64,
) -> Result<MseDist> {
    let mut acc =
        DistAccumulator::over_position(view.horizon, view.dims, position_dims, min_travel)?;
    acc.add(view, last_context)?;
    acc.finish()
}

/// Accumulates the per-node ratios of [`MseDist`] over several batches (pooled over nodes, so
/// the result equals that of one big view).
#[derive(Debug, Clone, PartialEq)]
pub struct DistAccumulator {
    horizon: usize,
    dims: usize,
    position_dims: usize,
    min_travel: f64,
    sum: Vec<f64>,
    included: Vec<usize>,
    valid: usize,
}

impl DistAccumulator {
    /// An empty accumulator for batches with `horizon` steps and `dims` coordinates, all of
    /// them position. Fails unless `min_travel` is finite and ≥ 0.
    pub fn new(horizon: usize, dims: usize, min_travel: f64) -> Result<Self> {
        Self::over_position(horizon, dims, dims.max(1), min_travel)
    }

    /// An empty accumulator for batches with `horizon` steps and `dims` state coordinates of
    /// which the first `position_dims` are the position that errors and travelled distances
    /// are measured over (see [`MseDist`]). Fails unless `1 ≤ position_dims ≤ max(dims, 1)`
    /// and `min_travel` is finite and ≥ 0.
    pub fn over_position(
        horizon: usize,
        dims: usize,
        position_dims: usize,
        min_travel: f64,
    ) -> Result<Self> {
        if position_dims == 0 || position_dims > dims.max(1) {
            return Err(MetricsError::InvalidParameter {
                name: "position_dims",
                reason: format!(
                    "need 1 ≤ position_dims ≤ {dims} (the state dims), found {position_dims}"
                ),
            });
        }
        if !(min_travel.is_finite() && min_travel >= 0.0) {
            return Err(MetricsError::InvalidParameter {
                name: "min_travel",
                reason: format!("need a finite value ≥ 0, found {min_travel}"),
            });
        }
        Ok(Self {
            horizon,
            dims,
            position_dims,
            min_travel,
            sum: Vec::new(),
            included: Vec::new(),
            valid: 0,
        })
    }

    /// Adds every valid node of `view`; `last_context` is `[B, N, D]` (see [`mse_dist`]).
    pub fn add(&mut self, view: &PredictionView<'_>, last_context: &[f32]) -> Result<()> {
        view.validate()?;
        check_same("horizon", self.horizon, view.horizon)?;
        check_same("dims", self.dims, view.dims)?;
        if self.sum.is_empty() {
            // allocated once a view backs the horizon with data (see StepAccumulator)
            self.sum = vec![0.0; self.horizon];
            self.included = vec![0; self.horizon];
        }
        check_len(
            "last_context",
            last_context.len(),
            &[("B", view.batch), ("N", view.nodes), ("D", view.dims)],
        )?;
        view.check_finite_at_valid("last_context", last_context, 1)?;
        let (h, d, p) = (view.horizon, view.dims, self.position_dims);
        for b in 0..view.batch {
            for n in 0..view.nodes {
                if !view.is_valid(b, n) {
                    continue;
                }
                let c = (b * view.nodes + n) * d;
                let mut prev = &last_context[c..c + p];
                let mut sse = 0.0f64;
                let mut travel = 0.0f64;
                for t in 0..h {
                    let i = view.at(b, t, n);
                    let y = &view.target[i..i + p];
                    sse += squared_distance(&view.pred[i..i + p], y);
                    travel += distance(y, prev);
                    prev = y;
                    if travel > self.min_travel {
                        let m = sse / ((t + 1) * p) as f64;
                        self.sum[t] += m / travel;
                        self.included[t] += 1;
                    }
                }
            }
        }
        self.valid += view.valid_nodes();
        Ok(())
    }

    /// `MSE_dist` of everything added; [`MetricsError::NoValidNodes`] if no valid node was
    /// added.
    pub fn finish(&self) -> Result<MseDist> {
        if self.valid == 0 {
            return Err(MetricsError::NoValidNodes);
        }
        Ok(MseDist {
            unit: ErrorUnit::Normalised,
            min_travel: self.min_travel,
            per_k: self
                .sum
                .iter()
                .zip(&self.included)
                .map(|(&s, &c)| (c > 0).then(|| s / c as f64))
                .collect(),
            excluded: self.included.iter().map(|&c| self.valid - c).collect(),
            included: self.included.clone(),
        })
    }
}

impl MseDist {
    /// Number of predicted steps `H`.
    pub fn horizon(&self) -> usize {
        self.per_k.len()
    }

    /// `MSE_dist(k)` (1-based `k`); `None` when no valid node moved within the first `k` steps.
    pub fn at(&self, k: usize) -> Result<Option<f64>> {
        check_k(k, self.horizon())?;
        Ok(self.per_k[k - 1])
    }

    /// The same values in millimetres: `MSE_dist` and `min_travel` multiplied by `s`.
    /// Fails with [`MetricsError::UnitMismatch`] unless `self` is in normalised units.
    pub fn to_mm(&self, scale: MmScale) -> Result<MseDist> {
        expect_normalised(self.unit)?;
        let s = scale.mm_per_unit();
        Ok(MseDist {
            unit: ErrorUnit::Millimetre,
            min_travel: self.min_travel * s,
            per_k: self.per_k.iter().map(|v| v.map(|x| x * s)).collect(),
            included: self.included.clone(),
            excluded: self.excluded.clone(),
        })
    }
}

/// All position metrics of one evaluation, in normalised units and (if a scale is given) in mm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionReport {
    /// Per-step errors in normalised units.
    pub steps: StepErrors,
    /// `MSE_dist` in normalised units.
    pub dist: MseDist,
    /// Per-step errors in mm², if a scale was given.
    pub steps_mm: Option<StepErrors>,
    /// `MSE_dist` in mm, if a scale was given.
    pub dist_mm: Option<MseDist>,
}

impl PositionReport {
    /// Computes [`step_errors`] and [`mse_dist`] of `view` and, if `scale` is given, their
    /// millimetre versions. `MSE_dist` uses every state coordinate as a position: for a state
    /// with more than positions (springs' `[pos, vel]`) use [`PositionReport::compute_over`].
    pub fn compute(
        view: &PredictionView<'_>,
        last_context: &[f32],
        min_travel: f64,
        scale: Option<MmScale>,
    ) -> Result<Self> {
        Self::compute_over(view, last_context, view.dims, min_travel, scale)
    }

    /// [`PositionReport::compute`] with `MSE_dist` over the first `position_dims` of the `D`
    /// state coordinates ([`mse_dist_over`]); the per-step errors use all `D`, as the loss.
    pub fn compute_over(
        view: &PredictionView<'_>,
        last_context: &[f32],
        position_dims: usize,
        min_travel: f64,
        scale: Option<MmScale>,
    ) -> Result<Self> {
        Self::from_errors(
            step_errors(view)?,
            mse_dist_over(view, last_context, position_dims, min_travel)?,
            scale,
        )
    }

    /// Bundles already computed (e.g. accumulated over batches) normalised errors and, if
    /// `scale` is given, their millimetre versions. Fails with [`MetricsError::UnitMismatch`]
    /// if `steps` or `dist` is not in normalised units.
    pub fn from_errors(steps: StepErrors, dist: MseDist, scale: Option<MmScale>) -> Result<Self> {
        expect_normalised(steps.unit)?;
        expect_normalised(dist.unit)?;
        let (steps_mm, dist_mm) = match scale {
            Some(s) => (Some(steps.to_mm(s)?), Some(dist.to_mm(s)?)),
            None => (None, None),
        };
        Ok(Self {
            steps,
            dist,
            steps_mm,
            dist_mm,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
    }

    /// B = 1, H = 2, N = 2, D = 2, hand-computed.
    #[test]
    fn per_step_mse_hand_computed() {
        // [b=0][t][n][d]
        let target = [0.0, 0.0, 1.0, 1.0, /* t=2 */ 0.0, 0.0, 1.0, 1.0];
        let pred = [1.0, 0.0, 1.0, 3.0, /* t=2 */ 2.0, 1.0, 0.0, 1.0];
        let v = PredictionView::new(&pred, &target, 1, 2, 2, 2);
        let s = step_errors(&v).unwrap();
        // t=1: (1 + 0 + 0 + 4)/4 = 1.25 ; t=2: (4 + 1 + 1 + 0)/4 = 1.5
        assert_eq!(s.per_step, vec![1.25, 1.5]);
        assert_eq!(s.count_per_step, 4);
        assert_eq!(s.error_at_step(2).unwrap(), 1.5);
        assert_eq!(s.mse_k(1).unwrap(), 1.25);
        assert_eq!(s.mse_k(2).unwrap(), 1.375);
        assert_eq!(s.cumulative(), vec![1.25, 2.75]);
        assert_eq!(s.mse_k_curve(), vec![1.25, 1.375]);
        assert!(matches!(
            s.mse_k(0),
            Err(MetricsError::StepOutOfRange { k: 0, horizon: 2 })
        ));
        assert!(matches!(
            s.error_at_step(3),
            Err(MetricsError::StepOutOfRange { k: 3, horizon: 2 })
        ));
    }

    /// A masked node with a huge error changes nothing; the count drops accordingly.
    #[test]
    fn masked_nodes_are_ignored() {
        // B = 2, H = 1, N = 2, D = 1; sample 1, node 1 masked.
        let target = [0.0, 0.0, 0.0, 0.0];
        let pred = [1.0, 2.0, 3.0, 1000.0];
        let mask = [true, true, true, false];
        let v = PredictionView::new(&pred, &target, 2, 1, 2, 1).with_mask(&mask);
        let s = step_errors(&v).unwrap();
        // (1 + 4 + 9) / 3
        assert!(close(s.per_step[0], 14.0 / 3.0));
        assert_eq!(s.count_per_step, 3);
        let none = [false; 4];
        let v = PredictionView::new(&pred, &target, 2, 1, 2, 1).with_mask(&none);
        assert_eq!(step_errors(&v), Err(MetricsError::NoValidNodes));
    }

    /// A masked node's values are ignored even when they are not finite (the `ForwardModel`
    /// contract asks finite predictions at present nodes only); at a present node NaN is an
    /// error naming its index.
    #[test]
    fn non_finite_values_at_masked_nodes_are_ignored() {
        // B = 2, H = 2, N = 2, D = 1; sample 1, node 1 masked.
        let target = [0.0, 0.0, 0.0, 0.0, 0.0, f32::INFINITY, 0.0, f32::NAN];
        let pred = [1.0, 2.0, 1.0, 2.0, 3.0, f32::NAN, 3.0, f32::NAN];
        let last = [0.0, 0.0, 0.0, f32::NAN];
        let mask = [true, true, true, false];
        let v = PredictionView::new(&pred, &target, 2, 2, 2, 1).with_mask(&mask);
        let s = step_errors(&v).unwrap();
        assert!(close(s.per_step[0], 14.0 / 3.0));
        assert!(close(s.per_step[1], 14.0 / 3.0));
        assert!(mse_dist(&v, &last, 0.0).is_ok());
        // The same NaN at a present node: sample 1, t = 1, node 0 is flat index 6.
        let mut bad = pred;
        bad[6] = f32::NAN;
        let v = PredictionView::new(&bad, &target, 2, 2, 2, 1).with_mask(&mask);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::NonFinite {
                field: "pred",
                index: 6,
                ..
            })
        ));
        // And in the last context frame.
        let last_bad = [0.0, 0.0, f32::NAN, 0.0];
        let v = PredictionView::new(&pred, &target, 2, 2, 2, 1).with_mask(&mask);
        assert!(matches!(
            mse_dist(&v, &last_bad, 0.0),
            Err(MetricsError::NonFinite {
                field: "last_context",
                index: 2,
                ..
            })
        ));
        // Without a mask every value counts.
        let v = PredictionView::new(&pred, &target, 2, 2, 2, 1);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::NonFinite { .. })
        ));
    }

    #[test]
    fn mm_scale_squares_for_mse_and_not_for_dist() {
        let scale = MmScale::from_min_max(-10.0, 30.0).unwrap();
        assert_eq!(scale.mm_per_unit(), 20.0);
        assert_eq!(scale.squared(), 400.0);
        // A normalised error of 0.1 is 2 mm: squared error 0.01 -> 4 mm².
        let target = [0.0f32];
        let pred = [0.1f32];
        let v = PredictionView::new(&pred, &target, 1, 1, 1, 1);
        let mm = step_errors(&v).unwrap().to_mm(scale).unwrap();
        assert_eq!(mm.unit, ErrorUnit::Millimetre);
        assert!((mm.per_step[0] - 4.0).abs() < 1e-5);
        assert!(matches!(
            mm.to_mm(scale),
            Err(MetricsError::UnitMismatch { .. })
        ));
        // The node moved 0.5 normalised units = 10 mm; MSE_dist = 0.01/0.5 = 0.02 → 0.4 mm.
        let ctx = [-0.5f32];
        let t2 = [0.0f32];
        let v = PredictionView::new(&pred, &t2, 1, 1, 1, 1);
        let d = mse_dist(&v, &ctx, 0.0).unwrap();
        assert!((d.at(1).unwrap().unwrap() - 0.02).abs() < 1e-7);
        let dmm = d.to_mm(scale).unwrap();
        assert!((dmm.at(1).unwrap().unwrap() - 0.4).abs() < 1e-6);
        assert_eq!(dmm.min_travel, 0.0);
        assert!(MmScale::from_min_max(1.0, 1.0).is_err());
        assert!(MmScale::from_min_max(f64::NAN, 1.0).is_err());
        assert!(MmScale::from_mm_per_unit(-2.0).is_err());
        // A square that overflows or underflows turned every squared error into inf (a zero
        // error into NaN) or 0.
        assert!(MmScale::from_mm_per_unit(1e200).is_err());
        assert!(MmScale::from_mm_per_unit(1e-200).is_err());
        assert!(MmScale::from_mm_per_unit(1e150).is_ok());
        // Read from JSON, the same check.
        let json = serde_json::to_string(&scale).unwrap();
        assert_eq!(serde_json::from_str::<MmScale>(&json).unwrap(), scale);
        assert!(serde_json::from_str::<MmScale>(r#"{"mm_per_unit":1e200}"#).is_err());
        assert!(serde_json::from_str::<MmScale>(r#"{"mm_per_unit":-1}"#).is_err());
    }

    /// `MSE_dist` over the position of a `[position, velocity]` state: the velocity's error and
    /// its change are in neither the squared error nor the travelled distance.
    #[test]
    fn mse_dist_over_the_position_only() {
        // B = 1, H = 2, N = 1, D = 2 (x, v); the position is dim 0.
        // context x = 0; target x = [1, 3] → L(1) = 1, L(2) = 3.
        // pred x = [2, 3] → squared errors 1, 0; the velocity is off by 10 everywhere.
        let ctx = [0.0f32, 50.0];
        let target = [1.0f32, 0.0, 3.0, -40.0];
        let pred = [2.0f32, 10.0, 3.0, -30.0];
        let v = PredictionView::new(&pred, &target, 1, 2, 1, 2);
        let d = mse_dist_over(&v, &ctx, 1, 0.0).unwrap();
        assert_eq!(d.at(1).unwrap(), Some(1.0));
        assert_eq!(d.at(2).unwrap(), Some(0.5 / 3.0));
        // The same numbers as a 1-D state of the position alone.
        let (c1, t1, p1) = ([0.0f32], [1.0f32, 3.0], [2.0f32, 3.0]);
        let one = PredictionView::new(&p1, &t1, 1, 2, 1, 1);
        assert_eq!(mse_dist(&one, &c1, 0.0).unwrap(), d);
        // Over all dims the velocity dominates both sums.
        let all = mse_dist(&v, &ctx, 0.0).unwrap();
        assert_ne!(all, d);
        assert_eq!(mse_dist_over(&v, &ctx, 2, 0.0).unwrap(), all);
        for bad in [0, 3] {
            assert!(matches!(
                mse_dist_over(&v, &ctx, bad, 0.0),
                Err(MetricsError::InvalidParameter {
                    name: "position_dims",
                    ..
                })
            ));
        }
    }

    /// Hand-computed `MSE_dist` with a node that never moves (excluded, not divided by zero), a
    /// node that starts moving at step 2, and a masked node.
    #[test]
    fn mse_dist_hand_computed() {
        // B = 1, H = 2, N = 4, D = 1.
        // node 0: context 0, target [1, 3]   → L(1) = 1, L(2) = 3
        // node 1: context 5, target [5, 5]   → never moves: excluded at every k
        // node 2: context 2, target [2, 4]   → L(1) = 0 (excluded), L(2) = 2
        // node 3: masked
        let ctx = [0.0, 5.0, 2.0, 7.0];
        let target = [1.0, 5.0, 2.0, 7.0, /* t=2 */ 3.0, 5.0, 4.0, 7.0];
        let pred = [2.0, 6.0, 3.0, 99.0, /* t=2 */ 3.0, 5.0, 6.0, 99.0];
        let mask = [true, true, true, false];
        let v = PredictionView::new(&pred, &target, 1, 2, 4, 1).with_mask(&mask);
        let d = mse_dist(&v, &ctx, DEFAULT_MIN_TRAVEL).unwrap();
        // k = 1: only node 0: m = 1, L = 1 → 1.
        assert!(close(d.per_k[0].unwrap(), 1.0));
        assert_eq!(d.included[0], 1);
        assert_eq!(d.excluded[0], 2);
        // k = 2: node 0: m = (1 + 0)/2 = 0.5, L = 3 → 1/6;
        //        node 2: m = (1 + 4)/2 = 2.5, L = 2 → 1.25. Mean = (1/6 + 5/4)/2 = 17/24.
        assert!(close(d.per_k[1].unwrap(), 17.0 / 24.0));
        assert_eq!(d.included[1], 2);
        assert_eq!(d.excluded[1], 1);
        // The plain MSE still counts the stationary node (3 valid nodes).
        let s = step_errors(&v).unwrap();
        assert!(close(s.per_step[0], (1.0 + 1.0 + 1.0) / 3.0));
        assert!(close(s.per_step[1], (0.0 + 0.0 + 4.0) / 3.0));
    }

    #[test]
    fn mse_dist_uses_euclidean_path_length() {
        // One node, D = 2: context (0,0) → (3,4) → (3,0): path 5 + 4 = 9 (displacement is 3).
        let ctx = [0.0, 0.0];
        let target = [3.0, 4.0, 3.0, 0.0];
        let pred = [3.0, 4.0, 3.0, 6.0];
        let v = PredictionView::new(&pred, &target, 1, 2, 1, 2);
        let d = mse_dist(&v, &ctx, 0.0).unwrap();
        assert_eq!(d.per_k[0], Some(0.0));
        // m(2) = 36 / (2·2) = 9; 9 / 9 = 1.
        assert!(close(d.per_k[1].unwrap(), 1.0));
    }

    #[test]
    fn nobody_moves_gives_none() {
        let ctx = [1.0, 1.0];
        let target = [1.0, 1.0];
        let pred = [2.0, 0.0];
        let v = PredictionView::new(&pred, &target, 1, 1, 2, 1);
        let d = mse_dist(&v, &ctx, DEFAULT_MIN_TRAVEL).unwrap();
        assert_eq!(d.per_k, vec![None]);
        assert_eq!(d.excluded, vec![2]);
        assert!(mse_dist(&v, &ctx, -1.0).is_err());
        assert!(mse_dist(&v, &ctx, f64::NAN).is_err());
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        // Horizons no data back: errors, not a capacity-overflow panic or an aborted
        // allocation of terabytes before the view was checked.
        for horizon in [usize::MAX, 1 << 40] {
            let v = PredictionView::new(&[], &[], 1, horizon, 2, 2);
            assert!(step_errors(&v).is_err());
            assert!(mse_dist(&v, &[0.0; 4], DEFAULT_MIN_TRAVEL).is_err());
            assert!(StepAccumulator::new(horizon, 2).add(&v).is_err());
        }
        let a = [0.0f32; 6];
        let v = PredictionView::new(&a, &a[..5], 1, 2, 3, 1);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::LengthMismatch {
                field: "target",
                expected: 6,
                found: 5,
                ..
            })
        ));
        let v = PredictionView::new(&a, &a, 1, 0, 3, 1);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::DimensionTooSmall {
                name: "horizon",
                ..
            })
        ));
        let mask = [true; 2];
        let v = PredictionView::new(&a, &a, 1, 2, 3, 1).with_mask(&mask);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::LengthMismatch {
                field: "node_mask",
                ..
            })
        ));
        let mut bad = [0.0f32; 6];
        bad[4] = f32::NAN;
        let v = PredictionView::new(&bad, &a, 1, 2, 3, 1);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::NonFinite {
                field: "pred",
                index: 4,
                ..
            })
        ));
        let v = PredictionView::new(&a, &a, 1, 2, 3, 1);
        assert!(matches!(
            mse_dist(&v, &a[..2], 0.0),
            Err(MetricsError::LengthMismatch {
                field: "last_context",
                ..
            })
        ));
        let v = PredictionView::new(&a, &a, usize::MAX, 2, 3, 1);
        assert!(matches!(
            step_errors(&v),
            Err(MetricsError::ShapeOverflow { .. })
        ));
    }

    #[test]
    fn accumulators_pool_batches_exactly() {
        // Two batches with different node counts and masks equal one concatenated view.
        let (p1, t1, c1, m1) = (
            [1.0f32, 2.0, 0.0, 1.0],
            [0.0f32, 0.0, 1.0, 1.0],
            [0.5f32, -1.0],
            [true, true],
        );
        let (p2, t2, c2, m2) = ([3.0f32, 5.0], [1.0f32, 2.0], [0.0f32], [true]);
        let mut s = StepAccumulator::new(2, 1);
        let mut d = DistAccumulator::new(2, 1, 0.0).unwrap();
        let v1 = PredictionView::new(&p1, &t1, 1, 2, 2, 1).with_mask(&m1);
        let v2 = PredictionView::new(&p2, &t2, 1, 2, 1, 1).with_mask(&m2);
        s.add(&v1).unwrap();
        s.add(&v2).unwrap();
        d.add(&v1, &c1).unwrap();
        d.add(&v2, &c2).unwrap();
        let s = s.finish().unwrap();
        // step 1: nodes (1-0)², (2-0)², (3-1)² → 9/3; step 2: 1, 0, 9 → 10/3.
        assert!(close(s.per_step[0], 3.0));
        assert!(close(s.per_step[1], 10.0 / 3.0));
        let d = d.finish().unwrap();
        // k = 1: ratios 1/0.5 = 2, 4/1 = 4, 4/1 = 4 → 10/3.
        assert!(close(d.per_k[0].unwrap(), 10.0 / 3.0));
        // k = 2: node a: m = (1+1)/2 = 1, L = 0.5+1 = 1.5; node b: m = 2, L = 2;
        //        node c: m = (4+9)/2 = 6.5, L = 2 → (2/3 + 1 + 3.25)/3.
        assert!(close(d.per_k[1].unwrap(), (2.0 / 3.0 + 1.0 + 3.25) / 3.0));
        let mut s = StepAccumulator::new(3, 1);
        assert!(matches!(
            s.add(&v1),
            Err(MetricsError::Mismatch {
                what: "horizon",
                expected: 3,
                found: 2
            })
        ));
        assert_eq!(s.finish(), Err(MetricsError::NoValidNodes));
        let mut d = DistAccumulator::new(2, 3, 0.0).unwrap();
        assert!(matches!(
            d.add(&v1, &c1),
            Err(MetricsError::Mismatch { what: "dims", .. })
        ));
    }

    #[test]
    fn report_bundles_both_units() {
        let ctx = [0.0f32];
        let target = [1.0f32, 2.0];
        let pred = [1.5f32, 2.0];
        let v = PredictionView::new(&pred, &target, 1, 2, 1, 1);
        let scale = MmScale::from_mm_per_unit(10.0).unwrap();
        // min_travel 0.5 (exact in binary, so the JSON round trip below is exact too).
        let r = PositionReport::compute(&v, &ctx, 0.5, Some(scale)).unwrap();
        assert_eq!(r.dist_mm.as_ref().unwrap().min_travel, 5.0);
        assert_eq!(r.steps.per_step, vec![0.25, 0.0]);
        assert_eq!(r.steps_mm.as_ref().unwrap().per_step, vec![25.0, 0.0]);
        assert_eq!(r.dist.per_k, vec![Some(0.25), Some(0.0625)]);
        assert_eq!(
            r.dist_mm.as_ref().unwrap().per_k,
            vec![Some(2.5), Some(0.625)]
        );
        let json = serde_json::to_string(&r).unwrap();
        let back: PositionReport = serde_json::from_str(&json).unwrap();
        assert_eq!(back, r);
    }

    /// With a `[pos, vel]` state, `compute_over` keeps the velocity out of `MSE_dist` (both
    /// the error and the travel) while the per-step errors use the whole state.
    #[test]
    fn report_over_the_position_ignores_the_velocity() {
        // B = N = 1, H = 2, D = 2: coordinate 0 a position, 1 a velocity.
        let ctx = [0.0f32, 0.0];
        let target = [1.0f32, 5.0, 2.0, 5.0];
        let pred = [1.5f32, 9.0, 2.0, 5.0];
        let v = PredictionView::new(&pred, &target, 1, 2, 1, 2);
        let r = PositionReport::compute_over(&v, &ctx, 1, 0.5, None).unwrap();
        assert_eq!(r.steps, step_errors(&v).unwrap());
        assert_eq!(r.dist.per_k, vec![Some(0.25), Some(0.0625)]);
        let all = PositionReport::compute(&v, &ctx, 0.5, None).unwrap();
        assert_ne!(all.dist.per_k, r.dist.per_k);
        assert!(PositionReport::compute_over(&v, &ctx, 3, 0.5, None).is_err());
    }
}
