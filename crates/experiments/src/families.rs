//! The adapters of the model families: how a [`ModelSpec`] and the profile's
//! [`FamilySettings`] become each crate's own configuration, and how its trained models are
//! wrapped as [`TrainedModel`]s.
//!
//! Settings map as follows (`extra` is then merged into the family's serde config, so any
//! field of it can be set from a profile):
//!
//! | family | hidden | epochs, batch_size, lr, patience | prediction step | context |
//! |---|---|---|---|---|
//! | LINEAR (`smg_baselines::LinearConfig`) | — (closed form) | not read (`extra.refine` carries its own) | `selection.horizon` | its 5 + 6 input frames |
//! | MLP (`MlpConfig`) | `hidden = [h, h]` | `train.*` | `train.windows.horizon` | its input frames |
//! | LSTM (`LstmConfig`) | `hidden` | `train.*` | `train.windows.horizon` | burn-in `min(50, context)` |
//! | NRI (`smg_gnn::NriTrainConfig`) | encoder and decoder hidden | `train.*` (Adam) | `prediction_steps` | 5 frames (RNN burn-in), 1 (MLP decoder) |
//!
//! Training is driven one epoch per call (`max_epochs_this_run = 1`) and resumed from the
//! family's checkpoint in the cell directory, which both draws the per-training progress bar
//! and makes an interrupted training continue exactly where it stopped (smg-nn's resume is
//! bit-identical). LINEAR's optional refinement runs in one call (each call repeats the
//! closed-form fit and ridge search); it is checkpointed every epoch all the same.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use smg_baselines::{
    FitOptions, LinearConfig, LinearModel, LstmConfig, LstmModel, MlpConfig, MlpModel,
};
use smg_data::{ForecastInput, ForwardModel, ModelError, StateTensor};
use smg_gnn::{DecoderKind, Nri, NriTrainConfig, Supervision};

use crate::error::{ExpError, Result};
use crate::profile::FamilySettings;
use crate::registry::{
    EdgeProbabilities, FitRequest, FitSummary, ModelKind, ModelSpec, TrainedModel,
};

/// Burn-in of the LSTM in the thesis (§5.2.3).
pub const LSTM_BURN_IN: usize = 50;
/// Burn-in of the NRI-rnn decoder in the thesis (§6.2.1: "the 5 time steps before").
pub const NRI_RNN_BURN_IN: usize = 5;

/// Checkpoint file of a training inside the cell's model directory.
pub const TRAIN_CHECKPOINT: &str = "train.ckpt";

/// Ground-truth frames the model is given before it predicts, out of the protocol's
/// `context` (the predicted frames are the same for every model; only the burn-in differs).
pub fn context_for(spec: &ModelSpec, context: usize) -> usize {
    match spec.kind {
        ModelKind::Lstm => LSTM_BURN_IN.min(context),
        ModelKind::NriRnn => NRI_RNN_BURN_IN.min(context),
        ModelKind::NriMlp => 1,
        ModelKind::HoldLast | ModelKind::Linear | ModelKind::Mlp => context,
    }
}

fn merge(base: &mut serde_json::Value, extra: &serde_json::Value) {
    match (base, extra) {
        (serde_json::Value::Object(b), serde_json::Value::Object(e)) => {
            for (k, v) in e {
                match b.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, e) => *b = e.clone(),
    }
}

/// Fields of each family's configuration that its row (`--model`, `--supervised`,
/// `--edge-types`, `--prediction-steps`, `--context`, `--encoder-frames`, or the profile's
/// protocol) or the seed loop sets: an extra that changed them would train another model than
/// the one its label, key and evaluation describe (an `edge_types` of 10 trained, then could
/// not be evaluated; a `decoder` of `mlp` under `nri-rnn` trained an NRI-mlp recorded as
/// NRI-rnn; a `train.seed` trained every seed alike and reported a spread of 0; a
/// `model.encoder_hidden` of 128 trained Table 6.3's "encoder 400" rows at 128). The
/// encoder width, patience and encoder dropout are owned only by rows that set their own
/// (`edge_type_encoder_hidden`, `edge_type_patience`, `supervised_encoder_dropout`); for the
/// other rows an extra may set them.
fn owned_fields(spec: &ModelSpec, settings: &FamilySettings) -> Vec<&'static str> {
    let mut owned = match spec.kind {
        ModelKind::Linear => vec!["selection.horizon", "refine.windows.horizon", "refine.seed"],
        ModelKind::Mlp => vec!["train.windows.horizon", "train.seed"],
        ModelKind::Lstm => vec!["train.windows.horizon", "train.seed", "burn_in"],
        ModelKind::NriMlp | ModelKind::NriRnn => vec![
            "model.edge_types",
            "model.decoder",
            "model.supervision",
            "model.init_seed",
            "context",
            "encoder_frames",
            "prediction_steps",
            "first_start",
            "train.seed",
        ],
        ModelKind::HoldLast => Vec::new(),
    };
    let trained = !matches!(spec.kind, ModelKind::Linear | ModelKind::HoldLast);
    if trained && spec.patience.is_some() {
        owned.push("train.patience");
    }
    if spec.kind.is_nri() {
        if spec.encoder_hidden.is_some() {
            owned.push("model.encoder_hidden");
        }
        if encoder_dropout(spec, settings).is_some() {
            owned.push("model.encoder_dropout");
        }
    }
    owned
}

/// The value at the dotted `path` of `v`, as JSON text.
fn extra_value(v: &serde_json::Value, path: &str) -> String {
    path.split('.')
        .try_fold(v, |v, k| v.as_object()?.get(k))
        .map_or_else(String::new, |x| x.to_string())
}

/// Whether the object `v` holds the dotted `path`.
fn has_path(v: &serde_json::Value, path: &str) -> bool {
    path.split('.')
        .try_fold(v, |v, k| v.as_object()?.get(k))
        .is_some()
}

/// `base` with `settings.extra` merged in, as the family's config type.
fn with_extra<T: Serialize + DeserializeOwned>(
    spec: &ModelSpec,
    base: &T,
    settings: &FamilySettings,
) -> Result<T> {
    let kind = spec.kind;
    let mut v = serde_json::to_value(base).map_err(|e| {
        ExpError::config(
            format!("models.{}", kind.name()),
            "a serialisable config",
            e,
        )
    })?;
    let extra = serde_json::Value::Object(settings.extra.clone());
    if let Some(f) = owned_fields(spec, settings)
        .iter()
        .find(|f| has_path(&extra, f))
    {
        return Err(ExpError::config(
            format!("models.{}.extra.{f}", kind.name()),
            "no value: the model's row or seed sets it (the model, --supervised, --edge-types, \
             --prediction-steps, --context, --encoder-frames or --seed; in a profile, the \
             protocol, e.g. edge_type_encoder_hidden, edge_type_patience, \
             supervised_encoder_dropout, or the seeds)",
            extra_value(&extra, f),
        ));
    }
    merge(&mut v, &extra);
    // serde drops fields it does not know: a misspelt one would silently train the default.
    // serde_ignored reports every field the config type did not take (null-valued ones too).
    let mut unknown = Vec::new();
    let config: T =
        serde_ignored::deserialize(v, |path| unknown.push(dotted(&path))).map_err(|e| {
            ExpError::config(
                format!("models.{}.extra", kind.name()),
                format!("fields of the {} configuration", kind.display()),
                e,
            )
        })?;
    if !unknown.is_empty() {
        return Err(ExpError::config(
            format!("models.{}.extra", kind.name()),
            format!("only fields of the {} configuration", kind.display()),
            format!("unknown field(s) {}", unknown.join(", ")),
        ));
    }
    Ok(config)
}

/// A field's path as written in the configuration (`input.state_frames`, `ridges.2`):
/// serde_ignored's own display marks options and newtypes with `?`, which no config file
/// spells.
fn dotted(path: &serde_ignored::Path<'_>) -> String {
    use serde_ignored::Path;
    let join = |parent: &Path<'_>, key: &str| {
        let p = dotted(parent);
        if p.is_empty() {
            key.to_string()
        } else {
            format!("{p}.{key}")
        }
    };
    match path {
        Path::Root => String::new(),
        Path::Seq { parent, index } => join(parent, &index.to_string()),
        Path::Map { parent, key } => join(parent, key),
        Path::Some { parent }
        | Path::NewtypeStruct { parent }
        | Path::NewtypeVariant { parent } => dotted(parent),
    }
}

fn family_err(spec: &ModelSpec, e: impl std::fmt::Display) -> ExpError {
    ExpError::Training {
        model: spec.label(),
        message: e.to_string(),
    }
}

fn settings_of<'a>(req: &FitRequest<'a>) -> Result<&'a FamilySettings> {
    req.settings.ok_or_else(|| {
        ExpError::config(
            format!("models.{}", req.spec.kind.name()),
            "training settings",
            "none",
        )
    })
}

fn train_settings(
    base: smg_baselines::TrainSettings,
    s: &FamilySettings,
    req: &FitRequest<'_>,
) -> smg_baselines::TrainSettings {
    smg_baselines::TrainSettings {
        epochs: s.epochs,
        batch_size: s.batch_size,
        lr: s.lr,
        patience: req.spec.patience.or(s.patience),
        seed: req.seed,
        windows: smg_baselines::Windows {
            horizon: req.spec.prediction_steps,
            stride: req.windows.stride,
            first_start: 0,
            max_per_sample: req.windows.max_per_sample,
            // Every family predicts the same frames, from the protocol's context on.
            first_prediction: Some(req.windows.context),
        },
        ..base
    }
}

/// The effective configuration of a baseline (for `cell.json`).
pub fn baseline_config(req: &FitRequest<'_>) -> Result<serde_json::Value> {
    let s = settings_of(req)?;
    let v = match req.spec.kind {
        ModelKind::Linear => serde_json::to_value(linear_config(req, s)?),
        ModelKind::Mlp => serde_json::to_value(mlp_config(req, s)?),
        ModelKind::Lstm => serde_json::to_value(lstm_config(req, s)?),
        _ => serde_json::to_value(nri_config(req, s)?),
    };
    v.map_err(|e| family_err(req.spec, e))
}

fn linear_config(req: &FitRequest<'_>, s: &FamilySettings) -> Result<LinearConfig> {
    let windows = smg_baselines::Windows {
        horizon: req.spec.prediction_steps,
        stride: req.windows.stride,
        first_start: 0,
        max_per_sample: req.windows.max_per_sample,
        // Every family predicts the same frames, from the protocol's context on.
        first_prediction: Some(req.windows.context),
    };
    // The optional refinement (`extra.refine`, its own training settings otherwise) trains on
    // the protocol's windows with the row's seed, as every other family does; `extra` may
    // change the rest of it.
    let refine = s
        .extra
        .get("refine")
        .is_some_and(|r| !r.is_null())
        .then(|| smg_baselines::TrainSettings {
            windows,
            seed: req.seed,
            ..smg_baselines::TrainSettings::default()
        });
    let base = LinearConfig {
        selection: windows,
        refine,
        ..LinearConfig::default()
    };
    with_extra(req.spec, &base, s)
}

fn mlp_config(req: &FitRequest<'_>, s: &FamilySettings) -> Result<MlpConfig> {
    let d = MlpConfig::default();
    let base = MlpConfig {
        hidden: vec![s.hidden, s.hidden],
        train: train_settings(d.train.clone(), s, req),
        ..d
    };
    with_extra(req.spec, &base, s)
}

fn lstm_config(req: &FitRequest<'_>, s: &FamilySettings) -> Result<LstmConfig> {
    let d = LstmConfig::default();
    let base = LstmConfig {
        hidden: s.hidden,
        burn_in: context_for(req.spec, req.windows.context),
        train: train_settings(d.train.clone(), s, req),
        ..d
    };
    with_extra(req.spec, &base, s)
}

/// The encoder dropout of an NRI row: the family's `supervised_encoder_dropout` for a
/// supervised row, the model's own (`None`) otherwise.
fn encoder_dropout(spec: &ModelSpec, s: &FamilySettings) -> Option<f64> {
    if spec.supervised {
        s.supervised_encoder_dropout
    } else {
        None
    }
}

fn nri_config(req: &FitRequest<'_>, s: &FamilySettings) -> Result<NriTrainConfig> {
    let d = NriTrainConfig::default();
    let ctx = context_for(req.spec, req.windows.context);
    let encoder = req.windows.encoder.map_or(req.windows.context, |r| r.len);
    let base = NriTrainConfig {
        model: smg_gnn::NriConfig {
            edge_types: req.spec.edge_types,
            encoder_hidden: req.spec.encoder_hidden.unwrap_or(s.hidden),
            decoder_hidden: s.hidden,
            decoder: if req.spec.kind == ModelKind::NriMlp {
                DecoderKind::Mlp
            } else {
                DecoderKind::Rnn
            },
            supervision: if req.spec.supervised {
                Supervision::Supervised
            } else {
                Supervision::Unsupervised
            },
            init_seed: req.seed,
            encoder_dropout: encoder_dropout(req.spec, s),
            ..d.model.clone()
        },
        encoder_start: 0,
        encoder_frames: encoder,
        context: ctx,
        prediction_steps: req.spec.prediction_steps,
        first_start: req.windows.context - ctx,
        stride: req.windows.stride,
        max_windows_per_sample: req.windows.max_per_sample,
        // Windows drawn independently, as the thesis' code trains (its encoder runs once per
        // window); `group_by_sample` would encode each sample once per batch.
        group_by_sample: false,
        train: smg_nn::TrainConfig {
            epochs: s.epochs,
            batch_size: s.batch_size,
            seed: req.seed,
            patience: req.spec.patience.or(s.patience),
            optimizer: smg_nn::OptimizerConfig::Adam {
                lr: s.lr,
                weight_decay: 0.0,
            },
            ..d.train.clone()
        },
    };
    with_extra(req.spec, &base, s)
}

/// A baseline model as a [`TrainedModel`].
struct Baseline<M> {
    model: M,
    save: fn(&M, &Path) -> smg_baselines::Result<()>,
}

impl<M: ForwardModel> ForwardModel for Baseline<M> {
    fn name(&self) -> &str {
        self.model.name()
    }
    fn num_params(&self) -> usize {
        self.model.num_params()
    }
    fn predict(&self, input: &ForecastInput) -> std::result::Result<StateTensor, ModelError> {
        self.model.predict(input)
    }
}

impl<M: ForwardModel + Send + Sync> TrainedModel for Baseline<M> {
    fn save(&self, dir: &Path) -> Result<()> {
        (self.save)(&self.model, dir).map_err(|e| ExpError::io("save model to", dir, e))
    }
}

/// An NRI model as a [`TrainedModel`] (with graphs).
struct NriModel(Nri);

impl ForwardModel for NriModel {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn num_params(&self) -> usize {
        self.0.num_params()
    }
    fn predict(&self, input: &ForecastInput) -> std::result::Result<StateTensor, ModelError> {
        self.0.predict(input)
    }
}

impl TrainedModel for NriModel {
    fn edge_probabilities(
        &self,
        input: &ForecastInput,
    ) -> Option<std::result::Result<EdgeProbabilities, ModelError>> {
        Some(self.0.infer_graph(input).map(|p| EdgeProbabilities {
            batch: p.batch,
            edges: p.nodes * p.nodes.saturating_sub(1),
            types: p.types,
            data: p.probs,
        }))
    }
    fn save(&self, dir: &Path) -> Result<()> {
        self.0
            .save(dir)
            .map_err(|e| ExpError::io("save model to", dir, e))
    }
}

fn summary(t: Option<&smg_nn::TrainReport>) -> FitSummary {
    FitSummary {
        epochs_done: t.map_or(0, |t| t.epochs_done),
        best_epoch: t.and_then(|t| t.best_epoch),
        best_valid: t.map(|t| t.best_valid).filter(|v| v.is_finite()),
        stopped_early: t.is_some_and(|t| t.stopped_early),
        // The training loop's epochs, summed over every process that ran them.
        seconds: t.map_or(0.0, |t| t.seconds),
    }
}

/// Trains a baseline or NRI model (see the module docs).
pub fn fit(req: &FitRequest<'_>) -> Result<(Box<dyn TrainedModel>, FitSummary)> {
    let s = settings_of(req)?;
    let ckpt = req.dir.join(TRAIN_CHECKPOINT);
    let opts = FitOptions {
        checkpoint: Some(ckpt.clone()),
        max_epochs_this_run: Some(1),
        progress: false,
    };
    let bar = req.progress;
    bar.set_length(s.epochs as u64);
    macro_rules! epochs {
        ($fit:expr, $report:expr) => {{
            loop {
                let out = $fit.map_err(|e| family_err(req.spec, e))?;
                let rep: Option<smg_nn::TrainReport> = $report(&out);
                bar.set_position(rep.as_ref().map_or(s.epochs, |r| r.epochs_done) as u64);
                if let Some(r) = &rep {
                    bar.set_message(format!(
                        "{} seed {}: valid {:.3e}",
                        req.spec.label(),
                        req.seed,
                        r.valid_losses.last().copied().unwrap_or(f64::NAN)
                    ));
                }
                if rep.as_ref().is_none_or(|r| r.finished) {
                    break (out, rep);
                }
            }
        }};
    }
    match req.spec.kind {
        ModelKind::Linear => {
            let cfg = linear_config(req, s)?;
            // Every call of LinearModel::fit solves the normal equations and scores every
            // ridge on the validation roll-out before it resumes the optional refinement, so a
            // refinement driven one epoch per call repeated that search every epoch: it runs
            // in one call (still checkpointed every epoch, so an interrupted one resumes).
            let whole = FitOptions {
                max_epochs_this_run: None,
                ..opts.clone()
            };
            let (out, rep) = epochs!(
                LinearModel::fit(req.train, req.valid, &cfg, &whole),
                |o: &smg_baselines::Trained<LinearModel>| o.report.train.clone()
            );
            Ok((
                Box::new(Baseline {
                    model: out.model,
                    save: LinearModel::save,
                }),
                summary(rep.as_ref()),
            ))
        }
        ModelKind::Mlp => {
            let cfg = mlp_config(req, s)?;
            let (out, rep) = epochs!(
                MlpModel::fit(req.train, req.valid, &cfg, &opts),
                |o: &smg_baselines::Trained<MlpModel>| o.report.train.clone()
            );
            Ok((
                Box::new(Baseline {
                    model: out.model,
                    save: MlpModel::save,
                }),
                summary(rep.as_ref()),
            ))
        }
        ModelKind::Lstm => {
            let cfg = lstm_config(req, s)?;
            let (out, rep) = epochs!(
                LstmModel::fit(req.train, req.valid, &cfg, &opts),
                |o: &smg_baselines::Trained<LstmModel>| o.report.train.clone()
            );
            Ok((
                Box::new(Baseline {
                    model: out.model,
                    save: LstmModel::save,
                }),
                summary(rep.as_ref()),
            ))
        }
        ModelKind::NriMlp | ModelKind::NriRnn => {
            let mut cfg = nri_config(req, s)?;
            cfg.train.checkpoint = Some(ckpt);
            cfg.train.max_epochs_this_run = Some(1);
            cfg.train.progress = false;
            let (train, valid) = nri_data(req.spec, req.train, req.valid)?;
            let ((model, _), rep) = epochs!(smg_gnn::fit(&train, &valid, &cfg), |o: &(
                Nri,
                smg_nn::TrainReport
            )| {
                Some(o.1.clone())
            });
            Ok((Box::new(NriModel(model)), summary(rep.as_ref())))
        }
        ModelKind::HoldLast => Err(family_err(req.spec, "the reference is not trained")),
    }
}

/// The data an NRI model of `spec` sees: for K = 3 the undirected ground truth becomes the
/// thesis' three types (no edge / toward the tip / toward the base, from frame 0 positions).
fn nri_data(
    spec: &ModelSpec,
    train: &smg_data::Dataset,
    valid: &smg_data::Dataset,
) -> Result<(smg_data::Dataset, smg_data::Dataset)> {
    Ok((
        eval_data(spec, train)?.into_owned(),
        eval_data(spec, valid)?.into_owned(),
    ))
}

/// The test data as `spec` must see it (K = 3 NRI: directed edge types; otherwise as is).
pub fn eval_data<'a>(
    spec: &ModelSpec,
    ds: &'a smg_data::Dataset,
) -> Result<std::borrow::Cow<'a, smg_data::Dataset>> {
    if spec.kind.is_nri() && spec.edge_types == 3 && ds.edges().is_some() {
        smg_gnn::directed_edge_types(ds, 1, 0)
            .map(std::borrow::Cow::Owned)
            .map_err(|e| family_err(spec, e))
    } else {
        Ok(std::borrow::Cow::Borrowed(ds))
    }
}

/// Loads a model saved by [`fit`].
pub fn load(spec: &ModelSpec, dir: &Path) -> Result<Box<dyn TrainedModel>> {
    let err = |e: &dyn std::fmt::Display| ExpError::Corrupt {
        path: dir.to_path_buf(),
        message: format!("cannot load {}: {e}", spec.label()),
    };
    Ok(match spec.kind {
        ModelKind::Linear => Box::new(Baseline {
            model: LinearModel::load(dir).map_err(|e| err(&e))?,
            save: LinearModel::save,
        }),
        ModelKind::Mlp => Box::new(Baseline {
            model: MlpModel::load(dir).map_err(|e| err(&e))?,
            save: MlpModel::save,
        }),
        ModelKind::Lstm => Box::new(Baseline {
            model: LstmModel::load(dir).map_err(|e| err(&e))?,
            save: LstmModel::save,
        }),
        ModelKind::NriMlp | ModelKind::NriRnn => {
            Box::new(NriModel(Nri::load(dir).map_err(|e| err(&e))?))
        }
        ModelKind::HoldLast => Box::new(smg_data::HoldLast),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An unsupervised row of `kind` (d = 2, ps = 10) without overrides.
    fn spec(kind: ModelKind) -> ModelSpec {
        ModelSpec::new(kind, false, 2, 10)
    }

    #[test]
    fn supervised_encoder_dropout_reaches_only_supervised_rows() {
        let s = FamilySettings {
            hidden: 8,
            epochs: 1,
            batch_size: 4,
            lr: 1e-3,
            patience: None,
            supervised_encoder_dropout: Some(0.5),
            extra: Default::default(),
        };
        let sup = ModelSpec::new(ModelKind::NriRnn, true, 2, 10);
        let unsup = ModelSpec::new(ModelKind::NriRnn, false, 2, 10);
        assert_eq!(encoder_dropout(&sup, &s), Some(0.5));
        assert_eq!(encoder_dropout(&unsup, &s), None);
        let none = FamilySettings {
            supervised_encoder_dropout: None,
            ..s
        };
        assert_eq!(encoder_dropout(&sup, &none), None);
    }

    #[test]
    fn misspelt_extra_fields_are_refused_by_path() {
        let mut s = FamilySettings {
            hidden: 8,
            epochs: 1,
            batch_size: 4,
            lr: 1e-3,
            patience: None,
            supervised_encoder_dropout: None,
            extra: Default::default(),
        };
        let base = smg_baselines::MlpConfig::default();
        assert!(with_extra(&spec(ModelKind::Mlp), &base, &s).is_ok());
        s.extra = serde_json::from_str(r#"{"hiden": [4], "train": {"epoks": 3}}"#).unwrap();
        let e = with_extra(&spec(ModelKind::Mlp), &base, &s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("models.mlp.extra"), "{e}");
        assert!(e.contains("hiden") && e.contains("train.epoks"), "{e}");
        // Known fields, nested ones and explicit nulls of optional fields pass.
        s.extra = serde_json::from_str(r#"{"hidden": [4], "train": {"epochs": 3}}"#).unwrap();
        let c = with_extra(&spec(ModelKind::Mlp), &base, &s).unwrap();
        assert_eq!((c.hidden, c.train.epochs), (vec![4], 3));
        let nri = smg_gnn::NriConfig::default();
        s.extra = serde_json::from_str(r#"{"encoder_dropout": null}"#).unwrap();
        assert!(with_extra(&spec(ModelKind::NriRnn), &nri, &s).is_ok());
        // A misspelt key is refused even when set to null, and inside an optional field the
        // path is spelt as written.
        s.extra = serde_json::from_str(r#"{"encoder_dropuot": null}"#).unwrap();
        let e = with_extra(&spec(ModelKind::NriRnn), &nri, &s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field(s) encoder_dropuot"), "{e}");
        let lin = smg_baselines::LinearConfig::default();
        s.extra = serde_json::from_str(r#"{"refine": {"epochs": 2, "batch_sise": 4}}"#).unwrap();
        let e = with_extra(&spec(ModelKind::Linear), &lin, &s)
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown field(s) refine.batch_sise"), "{e}");
    }

    #[test]
    fn extras_cannot_change_what_the_row_sets() {
        let mut s = FamilySettings {
            hidden: 8,
            epochs: 1,
            batch_size: 4,
            lr: 1e-3,
            patience: None,
            supervised_encoder_dropout: None,
            extra: Default::default(),
        };
        let nri = smg_gnn::NriTrainConfig::default();
        for (extra, field) in [
            (r#"{"model": {"edge_types": 10}}"#, "model.edge_types"),
            (r#"{"model": {"decoder": "mlp"}}"#, "model.decoder"),
            (
                r#"{"model": {"supervision": "encoder-only"}}"#,
                "model.supervision",
            ),
            (r#"{"prediction_steps": 3}"#, "prediction_steps"),
            (r#"{"context": 7, "model": {"tau": 0.7}}"#, "context"),
        ] {
            s.extra = serde_json::from_str(extra).unwrap();
            let e = with_extra(&spec(ModelKind::NriRnn), &nri, &s)
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("models.nri-rnn.extra.{field}")), "{e}");
        }
        // Other fields of the same objects stay settable.
        s.extra = serde_json::from_str(r#"{"model": {"tau": 0.7}, "stride": 3}"#).unwrap();
        let c = with_extra(&spec(ModelKind::NriRnn), &nri, &s).unwrap();
        assert_eq!((c.model.tau, c.stride), (0.7, 3));
        let mlp = smg_baselines::MlpConfig::default();
        s.extra = serde_json::from_str(r#"{"train": {"windows": {"horizon": 3}}}"#).unwrap();
        assert!(with_extra(&spec(ModelKind::Mlp), &mlp, &s).is_err());
        s.extra = serde_json::from_str(r#"{"train": {"windows": {"stride": 3}}}"#).unwrap();
        assert!(with_extra(&spec(ModelKind::Mlp), &mlp, &s).is_ok());
    }

    #[test]
    fn extras_cannot_change_seeds_or_the_rows_own_overrides() {
        let mut s = FamilySettings {
            hidden: 8,
            epochs: 1,
            batch_size: 4,
            lr: 1e-3,
            patience: None,
            supervised_encoder_dropout: Some(0.5),
            extra: Default::default(),
        };
        let nri = smg_gnn::NriTrainConfig::default();
        let mlp = smg_baselines::MlpConfig::default();
        let lstm = smg_baselines::LstmConfig::default();
        let lin = smg_baselines::LinearConfig::default();
        let refused = |spec: &ModelSpec, extra: &str, field: &str, s: &mut FamilySettings| {
            s.extra = serde_json::from_str(extra).unwrap();
            let e = match spec.kind {
                ModelKind::Linear => with_extra(spec, &lin, s).map(|_| ()),
                ModelKind::Mlp => with_extra(spec, &mlp, s).map(|_| ()),
                ModelKind::Lstm => with_extra(spec, &lstm, s).map(|_| ()),
                _ => with_extra(spec, &nri, s).map(|_| ()),
            }
            .unwrap_err()
            .to_string();
            assert!(
                e.contains(&format!("models.{}.extra.{field}", spec.kind.name())),
                "{e}"
            );
        };
        // The seed loop's fields, in every trained family.
        let nri_row = spec(ModelKind::NriRnn);
        refused(&nri_row, r#"{"train": {"seed": 1}}"#, "train.seed", &mut s);
        refused(
            &nri_row,
            r#"{"model": {"init_seed": 1}}"#,
            "model.init_seed",
            &mut s,
        );
        refused(
            &spec(ModelKind::Mlp),
            r#"{"train": {"seed": 1}}"#,
            "train.seed",
            &mut s,
        );
        refused(
            &spec(ModelKind::Lstm),
            r#"{"train": {"seed": 1}}"#,
            "train.seed",
            &mut s,
        );
        let linear = spec(ModelKind::Linear);
        refused(&linear, r#"{"refine": {"seed": 1}}"#, "refine.seed", &mut s);
        let e = r#"{"refine": {"windows": {"horizon": 3}}}"#;
        refused(&linear, e, "refine.windows.horizon", &mut s);
        // A row with its own encoder width and patience (Table 6.3's) owns them ...
        let mut wide = ModelSpec::new(ModelKind::NriRnn, false, 3, 10);
        wide.encoder_hidden = Some(400);
        wide.patience = Some(3);
        let e = r#"{"model": {"encoder_hidden": 128}}"#;
        refused(&wide, e, "model.encoder_hidden", &mut s);
        refused(
            &wide,
            r#"{"train": {"patience": 9}}"#,
            "train.patience",
            &mut s,
        );
        // ... the other rows take them from the extra.
        s.extra =
            serde_json::from_str(r#"{"model": {"encoder_hidden": 128}, "train": {"patience": 9}}"#)
                .unwrap();
        let c = with_extra(&nri_row, &nri, &s).unwrap();
        assert_eq!((c.model.encoder_hidden, c.train.patience), (128, Some(9)));
        // A supervised row with the profile's supervised_encoder_dropout owns the dropout; an
        // unsupervised row (the model's own dropout) does not.
        let sup = ModelSpec::new(ModelKind::NriRnn, true, 2, 10);
        let e = r#"{"model": {"encoder_dropout": 0.1}}"#;
        refused(&sup, e, "model.encoder_dropout", &mut s);
        s.extra = serde_json::from_str(e).unwrap();
        assert!(with_extra(&nri_row, &nri, &s).is_ok());
    }
}
