//! The one evaluation path every model goes through: roll out `H` steps on every window of a
//! test set, accumulate the per-step errors and `MSE_dist` with `smg-metrics`, and — for models
//! that infer graphs — score the inferred edges against the ground truth.

use serde::{Deserialize, Serialize};
use smg_data::{Dataset, ForecastWindow, FrameRange, WindowSpec};
use smg_metrics::{
    Confusion, DEFAULT_MIN_TRAVEL, DistAccumulator, EdgeMetrics, EdgeView, MseDist, PredictionView,
    StepAccumulator, StepErrors, argmax_types, matrix_to_edges,
};

use crate::error::{ExpError, Result};
use crate::registry::TrainedModel;

/// Connectivity scores of one evaluation: pooled over the samples of the test set (the scores
/// of their summed confusion matrix), and for the fixed labels also as the mean of the
/// samples' own scores, which is how the thesis' code averaged its F1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeEval {
    /// Number of edge types K.
    pub num_types: usize,
    /// Multi-class accuracy with the labels as predicted.
    pub edge_accuracy: Option<f64>,
    /// F1 of "edge present" (type ≠ 0) with the labels as predicted.
    pub edge_f1: Option<f64>,
    /// Accuracy under the best permutation of the predicted labels.
    pub edge_accuracy_perm: Option<f64>,
    /// F1 under the best permutation.
    pub edge_f1_perm: Option<f64>,
    /// Mean over the scored samples of each sample's accuracy, labels as predicted (`None` in
    /// records written before it was stored).
    #[serde(default)]
    pub edge_accuracy_sample_mean: Option<f64>,
    /// Mean over the scored samples of each sample's F1, labels as predicted — the thesis'
    /// aggregation (its test loop averages a per-sample F1); samples whose F1 is undefined
    /// (no edge in the truth nor in the prediction) are left out. `None` in older records.
    #[serde(default)]
    pub edge_f1_sample_mean: Option<f64>,
    /// That permutation (predicted type `p` read as `permutation[p]`).
    pub permutation: Vec<usize>,
    /// Samples scored.
    pub samples: usize,
}

/// One inferred graph for the figure (first sample of the test set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraphExample {
    /// N.
    pub nodes: usize,
    /// Node positions `[N, 3]` in mm at the last encoder frame.
    pub positions: Vec<[f32; 3]>,
    /// Node mask.
    pub present: Vec<bool>,
    /// Predicted edge type per edge (NRI order).
    pub predicted: Vec<u8>,
    /// Probability of the predicted type.
    pub confidence: Vec<f32>,
    /// Ground-truth type per edge, if the data has edges.
    pub truth: Option<Vec<u8>>,
}

/// Everything measured on one test set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// Number of windows evaluated.
    pub windows: usize,
    /// Steps rolled out.
    pub horizon: usize,
    /// Per-step errors (normalised units); `MSE_k` and the cumulative curve come from here.
    pub steps: StepErrors,
    /// `MSE_dist` (normalised units).
    pub dist: MseDist,
    /// mm² per normalised squared-error unit.
    pub mm2_factor: Option<f64>,
    /// Connectivity scores for graph-inferring models on data with edges.
    pub edges: Option<EdgeEval>,
    /// One inferred graph for figures.
    pub graph: Option<GraphExample>,
}

impl EvalMetrics {
    /// Checks what a stored record could get wrong that the evaluation never writes: the
    /// protocol's `horizon` steps everywhere, finite non-negative errors in normalised units,
    /// a positive mm² factor, scores in [0, 1]. A record edited or damaged by hand was
    /// reported as it stood (a negative MSE, MSE_5 in the MSE_10 column for `horizon: 5`).
    pub fn check(&self, horizon: usize) -> std::result::Result<(), String> {
        let lens = [
            ("horizon", self.horizon),
            ("steps.per_step", self.steps.per_step.len()),
            ("dist.per_k", self.dist.per_k.len()),
            ("dist.included", self.dist.included.len()),
            ("dist.excluded", self.dist.excluded.len()),
        ];
        if let Some((field, n)) = lens.iter().find(|(_, n)| *n != horizon) {
            return Err(format!(
                "`{field}` has {n} steps, the protocol's horizon is {horizon}"
            ));
        }
        if self.windows == 0 {
            return Err("`windows` is 0: no window was evaluated".into());
        }
        let unit = smg_metrics::ErrorUnit::Normalised;
        if self.steps.unit != unit || self.dist.unit != unit {
            return Err("the errors are not in normalised units".into());
        }
        let values = self
            .steps
            .per_step
            .iter()
            .copied()
            .chain(self.dist.per_k.iter().flatten().copied());
        if let Some(v) = values.into_iter().find(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(format!("an error of {v}: expected finite values >= 0"));
        }
        if let Some(f) = self.mm2_factor
            && !(f.is_finite() && f > 0.0)
        {
            return Err(format!("`mm2_factor` is {f}: expected a finite factor > 0"));
        }
        if let Some(e) = &self.edges {
            let scores = [
                ("edge_accuracy", e.edge_accuracy),
                ("edge_f1", e.edge_f1),
                ("edge_accuracy_perm", e.edge_accuracy_perm),
                ("edge_f1_perm", e.edge_f1_perm),
                ("edge_accuracy_sample_mean", e.edge_accuracy_sample_mean),
                ("edge_f1_sample_mean", e.edge_f1_sample_mean),
            ];
            for (field, v) in scores {
                if let Some(v) = v
                    && !(0.0..=1.0).contains(&v)
                {
                    return Err(format!(
                        "`edges.{field}` is {v}: expected a score in [0, 1]"
                    ));
                }
            }
        }
        Ok(())
    }

    /// `MSE_k`: mean squared error over the first `k` predicted steps (normalised units).
    pub fn mse_k(&self, k: usize) -> Result<f64> {
        Ok(self.steps.mse_k(k)?)
    }

    /// `MSE_dist` after `k` steps.
    pub fn mse_dist_k(&self, k: usize) -> Result<Option<f64>> {
        Ok(self.dist.at(k)?)
    }
}

/// The evaluation windows: `horizon` steps after `context` frames, starts `0, stride, …`,
/// encoder frames `0 .. encoder_frames`.
pub fn eval_spec(
    context: usize,
    horizon: usize,
    stride: usize,
    max_per_sample: Option<usize>,
    encoder_frames: usize,
) -> WindowSpec {
    WindowSpec {
        context,
        horizon,
        first_start: 0,
        stride,
        max_per_sample,
        encoder: Some(FrameRange::new(0, encoder_frames)),
    }
}

/// Evaluates `model` on every window of `ds` (normalised units) in batches of `batch`.
/// Deterministic: windows are visited in order and accumulated in that order.
pub fn evaluate(
    model: &dyn TrainedModel,
    ds: &Dataset,
    spec: &WindowSpec,
    batch: usize,
    mm2_factor: Option<f64>,
) -> Result<EvalMetrics> {
    if batch == 0 {
        return Err(ExpError::config("protocol.eval_batch", "at least 1", 0));
    }
    let windows = spec.windows(ds)?;
    if windows.is_empty() {
        return Err(ExpError::config(
            "protocol",
            "at least one evaluation window",
            "none",
        ));
    }
    let d = ds.dims();
    let mut steps = StepAccumulator::new(spec.horizon, d.state_dims);
    // MSE_dist over the position: the data's first quantity (the soft hand's whole 3-D state;
    // the springs' 2-D position, not its velocity).
    let position_dims = ds.quantities().first().map_or(d.state_dims, |q| q.dims);
    let mut dist = DistAccumulator::over_position(
        spec.horizon,
        d.state_dims,
        position_dims,
        DEFAULT_MIN_TRAVEL,
    )?;
    let mut confusions: Vec<Confusion> = Vec::new();
    let mut num_types = None;
    let mut graph = None;
    let mut scored_sample = vec![false; ds.samples()];
    for chunk in windows.chunks(batch) {
        let fb = ds.forecast_batch(spec, chunk)?;
        let input = &fb.input;
        let pred = model.predict(input)?;
        input.check_prediction(model.name(), &pred)?;
        let b = input.batch();
        let (n, ds_) = (d.nodes, d.state_dims);
        let view = PredictionView::new(&pred.data, &fb.target.data, b, spec.horizon, n, ds_)
            .with_mask(&input.mask);
        let last = spec.context - 1;
        let mut last_ctx = Vec::with_capacity(b * n * ds_);
        for i in 0..b {
            last_ctx.extend_from_slice(input.context.state.frame(i, last));
        }
        steps.add(&view)?;
        dist.add(&view, &last_ctx)?;
        if let Some(probs) = model.edge_probabilities(input) {
            let probs = probs?;
            graph_scores(
                ds,
                chunk,
                &probs,
                &mut scored_sample,
                &mut confusions,
                &mut num_types,
                &mut graph,
                spec,
            )?;
        }
    }
    let edges = match num_types {
        Some(k) if !confusions.is_empty() => {
            let m = EdgeMetrics::from_confusions(&confusions, k)?;
            Some(EdgeEval {
                num_types: k,
                edge_accuracy: m.fixed.pooled.accuracy,
                edge_f1: m.fixed.pooled.f1,
                edge_accuracy_perm: m.best_permutation.pooled.accuracy,
                edge_f1_perm: m.best_permutation.pooled.f1,
                edge_accuracy_sample_mean: m.fixed.sample_mean.accuracy,
                edge_f1_sample_mean: m.fixed.sample_mean.f1,
                permutation: m.best_permutation.permutation,
                samples: confusions.len(),
            })
        }
        _ => None,
    };
    Ok(EvalMetrics {
        windows: windows.len(),
        horizon: spec.horizon,
        steps: steps.finish()?,
        dist: dist.finish()?,
        mm2_factor,
        edges,
        graph,
    })
}

/// Scores the graph of the first window of every sample in `chunk` (all windows of a sample
/// share its encoder frames, so later windows would only repeat it).
#[allow(clippy::too_many_arguments)]
fn graph_scores(
    ds: &Dataset,
    chunk: &[ForecastWindow],
    probs: &crate::registry::EdgeProbabilities,
    scored: &mut [bool],
    confusions: &mut Vec<Confusion>,
    num_types: &mut Option<usize>,
    graph: &mut Option<GraphExample>,
    spec: &WindowSpec,
) -> Result<()> {
    let d = ds.dims();
    let e = d.nodes * d.nodes.saturating_sub(1);
    if probs.batch != chunk.len()
        || probs.edges != e
        || probs.data.len() != e * probs.types * probs.batch
    {
        return Err(ExpError::Model(smg_data::ModelError::Shape {
            field: "edge probabilities",
            expected: format!("[B={}, E={e}, K] values", chunk.len()),
            found: format!(
                "[{}, {}, {}] with {} values",
                probs.batch,
                probs.edges,
                probs.types,
                probs.data.len()
            ),
        }));
    }
    let k = probs.types;
    *num_types = Some(k);
    let labels = argmax_types(&probs.data, probs.batch, e, k)?;
    for (i, w) in chunk.iter().enumerate() {
        if scored[w.sample] {
            continue;
        }
        scored[w.sample] = true;
        let pred: Vec<u8> = labels[i * e..(i + 1) * e]
            .iter()
            .map(|&t| t as u8)
            .collect();
        let truth = match ds.sample_edges(w.sample) {
            // With two types the model's training reads any non-zero type as an edge
            // (smg-gnn's labels); the scoring reads the data the same way.
            Some(m) => Some(
                matrix_to_edges(m, 1, d.nodes)?
                    .into_iter()
                    .map(|t| if k == 2 { u8::from(t != 0) } else { t })
                    .collect::<Vec<u8>>(),
            ),
            None => None,
        };
        if let Some(t) = &truth {
            let mask = ds.sample_mask(w.sample);
            let view = EdgeView::new(&pred, t, 1, d.nodes, k).with_mask(mask);
            confusions.extend(view.confusions()?);
        }
        if graph.is_none() && d.state_dims >= 2 {
            let frame = spec.encoder.map_or(spec.context - 1, |r| r.end() - 1);
            let mut norm_pos: Vec<f32> = Vec::with_capacity(d.nodes * d.state_dims);
            for n in 0..d.nodes {
                norm_pos.extend_from_slice(ds.state_at(w.sample, frame, n));
            }
            if let Some(nm) = ds.normalisation() {
                nm.denormalise_state(&mut norm_pos)?;
            }
            let positions = (0..d.nodes)
                .map(|n| {
                    let p = &norm_pos[n * d.state_dims..(n + 1) * d.state_dims];
                    [p[0], p[1], p.get(2).copied().unwrap_or(0.0)]
                })
                .collect();
            let confidence = (0..e)
                .map(|j| probs.data[(i * e + j) * k + labels[i * e + j]])
                .collect();
            *graph = Some(GraphExample {
                nodes: d.nodes,
                positions,
                present: ds.sample_mask(w.sample).to_vec(),
                predicted: pred,
                confidence,
                truth,
            });
        }
    }
    Ok(())
}
