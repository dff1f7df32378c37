//! The model registry: every model family plugs into the suite through one small adapter.
//!
//! A [`ModelSpec`] names a model (kind, supervision, edge types, prediction step); [`fit`]
//! trains it, [`load`] reads a trained one back, and both return a [`TrainedModel`] — a
//! [`ForwardModel`] that may also infer graphs. To add a family: give it a [`ModelKind`] and
//! an arm in the families' `fit` and `load`, and nothing else changes (experiments, caching,
//! evaluation and reports only see [`TrainedModel`]). Every family is part of every build.

use std::path::Path;

use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use smg_data::{Dataset, ForecastInput, ForwardModel, HoldLast, ModelError, WindowSpec};

use crate::error::Result;
use crate::profile::FamilySettings;

/// The model families of the thesis (plus the persistence reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// Repeat the last observed frame (no parameters): the floor every model must beat.
    HoldLast,
    /// LINEAR baseline.
    Linear,
    /// MLP baseline.
    Mlp,
    /// LSTM baseline.
    Lstm,
    /// NRI with the MLP (Markovian) decoder.
    NriMlp,
    /// NRI with the RNN decoder.
    NriRnn,
}

/// Every kind, in report order.
pub const ALL_KINDS: [ModelKind; 6] = [
    ModelKind::HoldLast,
    ModelKind::Linear,
    ModelKind::Mlp,
    ModelKind::Lstm,
    ModelKind::NriMlp,
    ModelKind::NriRnn,
];

impl ModelKind {
    /// CLI and profile name: `hold-last`, `linear`, `mlp`, `lstm`, `nri-mlp`, `nri-rnn`.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::HoldLast => "hold-last",
            ModelKind::Linear => "linear",
            ModelKind::Mlp => "mlp",
            ModelKind::Lstm => "lstm",
            ModelKind::NriMlp => "nri-mlp",
            ModelKind::NriRnn => "nri-rnn",
        }
    }

    /// The name as the thesis prints it (`LINEAR`, `NRI-rnn`, …).
    pub fn display(self) -> &'static str {
        match self {
            ModelKind::HoldLast => "hold-last (reference)",
            ModelKind::Linear => "LINEAR",
            ModelKind::Mlp => "MLP",
            ModelKind::Lstm => "LSTM",
            ModelKind::NriMlp => "NRI-mlp",
            ModelKind::NriRnn => "NRI-rnn",
        }
    }

    /// Parses [`ModelKind::name`].
    pub fn parse(name: &str) -> Option<Self> {
        ALL_KINDS.into_iter().find(|k| k.name() == name)
    }

    /// Whether the model infers a graph (NRI).
    pub fn is_nri(self) -> bool {
        matches!(self, ModelKind::NriMlp | ModelKind::NriRnn)
    }

    /// Whether the model is trained (everything but the reference).
    pub fn is_trained(self) -> bool {
        self != ModelKind::HoldLast
    }
}

/// One model configuration of an experiment.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ModelSpec {
    /// The family.
    pub kind: ModelKind,
    /// NRI only: decode on the ground-truth graph and train the encoder on it.
    pub supervised: bool,
    /// NRI only: number of edge types K (0 for other models).
    pub edge_types: usize,
    /// Steps the model is trained to predict (0 for the untrained reference).
    pub prediction_steps: usize,
    /// NRI only: encoder hidden width instead of the family's `hidden` (the thesis widens
    /// the encoder to 400 in the edge-type experiment, §6.3.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder_hidden: Option<usize>,
    /// Early-stopping patience instead of the family's (the thesis reduces it in the
    /// edge-type experiment).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patience: Option<usize>,
}

impl ModelSpec {
    /// A canonical spec: non-NRI models ignore supervision and edge types, the reference also
    /// the prediction step (so equal models get equal keys).
    pub fn new(
        kind: ModelKind,
        supervised: bool,
        edge_types: usize,
        prediction_steps: usize,
    ) -> Self {
        let nri = kind.is_nri();
        Self {
            kind,
            supervised: nri && supervised,
            edge_types: if nri { edge_types } else { 0 },
            prediction_steps: if kind.is_trained() {
                prediction_steps
            } else {
                0
            },
            encoder_hidden: None,
            patience: None,
        }
    }

    /// The spec with an encoder width and an early-stopping patience overriding the
    /// family's settings (`None` keeps them; the encoder width applies to NRI only, the
    /// patience to trained models only).
    pub fn with_overrides(
        mut self,
        encoder_hidden: Option<usize>,
        patience: Option<usize>,
    ) -> Self {
        if self.kind.is_nri() {
            self.encoder_hidden = encoder_hidden;
        }
        if self.kind.is_trained() {
            self.patience = patience;
        }
        self
    }

    /// Report label, e.g. `NRI-rnn, unsupervised, d=2, ps=10`.
    pub fn label(&self) -> String {
        let mut s = self.kind.display().to_string();
        if self.kind.is_nri() {
            s.push_str(if self.supervised {
                ", supervised"
            } else {
                ", unsupervised"
            });
            s.push_str(&format!(", d={}", self.edge_types));
        }
        if self.kind.is_trained() {
            s.push_str(&format!(", ps={}", self.prediction_steps));
        }
        if let Some(h) = self.encoder_hidden {
            s.push_str(&format!(", encoder {h}"));
        }
        if let Some(p) = self.patience {
            s.push_str(&format!(", patience {p}"));
        }
        s
    }

    /// File-name slug, e.g. `nri-rnn-unsup-k2-ps10`.
    pub fn slug(&self) -> String {
        let mut s = self.kind.name().to_string();
        if self.kind.is_nri() {
            s.push_str(if self.supervised { "-sup" } else { "-unsup" });
            s.push_str(&format!("-k{}", self.edge_types));
        }
        if self.kind.is_trained() {
            s.push_str(&format!("-ps{}", self.prediction_steps));
        }
        if let Some(h) = self.encoder_hidden {
            s.push_str(&format!("-enc{h}"));
        }
        if let Some(p) = self.patience {
            s.push_str(&format!("-pat{p}"));
        }
        s
    }
}

/// Edge-type probabilities `[B, E, K]` (row-major) in NRI edge order: edge `e = (i, j)`,
/// `i ≠ j`, row-major over receivers `i` then senders `j`.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeProbabilities {
    /// B.
    pub batch: usize,
    /// E = N(N − 1).
    pub edges: usize,
    /// K.
    pub types: usize,
    /// `batch · edges · types` values.
    pub data: Vec<f32>,
}

/// A trained model as the suite sees it.
pub trait TrainedModel: ForwardModel + Send + Sync {
    /// Edge-type probabilities of the graph the model infers for each batch item, or `None`
    /// for models without a graph.
    fn edge_probabilities(
        &self,
        input: &ForecastInput,
    ) -> Option<std::result::Result<EdgeProbabilities, ModelError>> {
        let _ = input;
        None
    }

    /// Writes the model's files into `dir` (created by the caller).
    fn save(&self, dir: &Path) -> Result<()>;
}

impl TrainedModel for HoldLast {
    fn save(&self, _dir: &Path) -> Result<()> {
        Ok(())
    }
}

/// What a training run did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitSummary {
    /// Epochs trained (0 for the reference).
    pub epochs_done: usize,
    /// Epoch (0-based) whose parameters were kept.
    pub best_epoch: Option<usize>,
    /// Its validation loss.
    pub best_valid: Option<f64>,
    /// Whether early stopping ended training.
    pub stopped_early: bool,
    /// Wall time of the training (not part of any key): the training loop's epochs summed over
    /// every process that ran them (a resumed training counts all its epochs), or the whole
    /// fit's time for a model fitted without a training loop (LINEAR's least squares; a LINEAR
    /// refined by gradient steps, `extra.refine`, counts its refinement epochs only).
    pub seconds: f64,
}

/// Everything a family needs to train one model.
#[derive(Debug)]
pub struct FitRequest<'a> {
    /// What to train.
    pub spec: &'a ModelSpec,
    /// The family's settings (`None` only for the reference).
    pub settings: Option<&'a FamilySettings>,
    /// Training split (normalised).
    pub train: &'a Dataset,
    /// Validation split (normalised, same normalisation).
    pub valid: &'a Dataset,
    /// Training windows (horizon = the prediction step, encoder window for NRI).
    pub windows: &'a WindowSpec,
    /// Training seed.
    pub seed: u64,
    /// Directory for checkpoints (a resumed training continues from them).
    pub dir: &'a Path,
    /// Per-training progress bar (length and position are set by the family).
    pub progress: &'a ProgressBar,
}

/// Trains `req.spec`.
///
/// The summary's [`FitSummary::seconds`] is the training loop's wall time summed over its
/// resumptions; a fit without a training loop (the reference, LINEAR's least squares:
/// `epochs_done == 0`) reports the wall time of this call instead.
pub fn fit(req: &FitRequest<'_>) -> Result<(Box<dyn TrainedModel>, FitSummary)> {
    let t0 = std::time::Instant::now();
    let (model, mut fit) = fit_model(req)?;
    if fit.epochs_done == 0 {
        fit.seconds = t0.elapsed().as_secs_f64();
    }
    Ok((model, fit))
}

fn fit_model(req: &FitRequest<'_>) -> Result<(Box<dyn TrainedModel>, FitSummary)> {
    match req.spec.kind {
        ModelKind::HoldLast => Ok((
            Box::new(HoldLast),
            FitSummary {
                epochs_done: 0,
                best_epoch: None,
                best_valid: None,
                stopped_early: false,
                seconds: 0.0,
            },
        )),
        _ => crate::families::fit(req),
    }
}

/// Loads a model trained by [`fit`] and saved with [`TrainedModel::save`] into `dir`.
pub fn load(spec: &ModelSpec, dir: &Path) -> Result<Box<dyn TrainedModel>> {
    crate::families::load(spec, dir)
}

/// Ground-truth frames `spec` is given before predicting (its burn-in), out of `context`.
pub fn context_for(spec: &ModelSpec, context: usize) -> usize {
    crate::families::context_for(spec, context)
}

/// A test set as `spec` must see it (e.g. directed edge types for K = 3 NRI).
pub fn eval_data<'a>(spec: &ModelSpec, ds: &'a Dataset) -> Result<std::borrow::Cow<'a, Dataset>> {
    crate::families::eval_data(spec, ds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_are_canonical_and_named() {
        let a = ModelSpec::new(ModelKind::Mlp, true, 3, 10);
        assert_eq!(a, ModelSpec::new(ModelKind::Mlp, false, 0, 10));
        assert_eq!(a.slug(), "mlp-ps10");
        let n = ModelSpec::new(ModelKind::NriRnn, false, 2, 10);
        assert_eq!(n.slug(), "nri-rnn-unsup-k2-ps10");
        assert_eq!(n.label(), "NRI-rnn, unsupervised, d=2, ps=10");
        assert_eq!(
            ModelSpec::new(ModelKind::HoldLast, true, 2, 10).slug(),
            "hold-last"
        );
        for k in ALL_KINDS {
            assert_eq!(ModelKind::parse(k.name()), Some(k));
        }
    }
}
