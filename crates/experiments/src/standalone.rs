//! Models outside the suite: train one model on any data set file and evaluate, query or roll
//! it out later (the `smg train | evaluate | infer-graph | predict` commands).
//!
//! A model directory holds `smg-model.json` (what was trained, on which windows, and the
//! normalisation of its training set) and `model/` (the family's files). Data given to a
//! trained model are normalised with the model's own statistics, so files in original units
//! (ours or imported `.npy`) can be passed as they are; they must hold the state quantities
//! of the model's training data in the same units ([`check_quantities`]).

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use smg_data::{Dataset, Normalisation, Quantity, StateTensor, Units, WindowSpec};

use crate::error::{ExpError, Result};
use crate::eval::{self, EvalMetrics};
use crate::profile::FamilySettings;
use crate::registry::{self, FitRequest, FitSummary, ModelSpec, TrainedModel};
use crate::store;

/// File name of the model record.
pub const MODEL_RECORD: &str = "smg-model.json";
/// Format key of the model record.
pub const MODEL_FORMAT: &str = "smg-experiments/standalone-model/v1";

/// What a model directory holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    /// The model.
    pub spec: ModelSpec,
    /// Its training settings.
    pub settings: Option<FamilySettings>,
    /// Context frames of the protocol it was trained with (the model uses its own burn-in
    /// out of these).
    pub context: usize,
    /// Encoder frames `0 .. encoder_frames` (NRI).
    pub encoder_frames: usize,
    /// Training seed.
    pub seed: u64,
    /// The normalisation of its training set.
    pub normalisation: Normalisation,
    /// Trainable parameters.
    pub params: usize,
    /// The training.
    pub fit: FitSummary,
    /// The training and validation files.
    pub trained_on: Vec<String>,
    /// The state quantities of its training set, with their units: data given to the model
    /// must have the same (`None` in records written before they were kept: not checked).
    #[serde(default)]
    pub quantities: Option<Vec<Quantity>>,
}

/// Settings of [`train`].
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The model.
    pub spec: ModelSpec,
    /// Family settings (ignored for the reference).
    pub settings: FamilySettings,
    /// Context frames (burn-in budget).
    pub context: usize,
    /// Encoder frames (NRI).
    pub encoder_frames: usize,
    /// Distance between training window starts.
    pub stride: usize,
    /// Training seed.
    pub seed: u64,
    /// Output directory.
    pub out: PathBuf,
    /// Draw a progress bar (only on a terminal).
    pub progress: bool,
}

/// Checks that `ds` holds the state quantities (names, dimensions and units) the model was
/// trained on: data in another unit (`cm` for a model of `mm`) would be normalised with the
/// model's statistics and scored in the wrong unit, silently.
pub fn check_quantities(ds: &Dataset, expected: Option<&[Quantity]>) -> Result<()> {
    match expected {
        Some(q) if ds.quantities() != q => {
            Err(ExpError::Data(smg_data::DataError::InvalidArgument {
                field: "quantities",
                expected: format!(
                    "those of the model's training data, {}",
                    smg_data::describe_quantities(q)
                ),
                found: smg_data::describe_quantities(ds.quantities()),
            }))
        }
        _ => Ok(()),
    }
}

fn to_model_units(ds: &Dataset, norm: &Normalisation) -> Result<Dataset> {
    let mut d = match ds.units() {
        Units::Original => ds.clone(),
        Units::Normalised => ds.to_original()?,
    };
    d.set_normalisation(Some(norm.clone()))?;
    Ok(d.to_normalised()?)
}

/// Trains `opts.spec` on `train` (validation: `valid`) and writes the model directory.
/// The normalisation is fitted on `train` (or taken from it if it already carries one).
pub fn train(
    train: &Dataset,
    valid: &Dataset,
    files: &[&Path],
    opts: &TrainOptions,
) -> Result<ModelRecord> {
    // Errors of the data name the file (files = [training, validation] when given).
    let file = |k: usize| {
        move |e: ExpError| match (e, files.get(k)) {
            (ExpError::Data(source), Some(p)) => ExpError::DataFile {
                path: p.to_path_buf(),
                source,
            },
            (e, _) => e,
        }
    };
    let norm = match train.normalisation() {
        Some(n) => n.clone(),
        None => {
            let mut t = train.clone();
            t.fit_normalisation()
                .map_err(ExpError::from)
                .map_err(file(0))?
                .clone()
        }
    };
    check_quantities(valid, Some(train.quantities())).map_err(file(1))?;
    let (tr, va) = (
        to_model_units(train, &norm).map_err(file(0))?,
        to_model_units(valid, &norm).map_err(file(1))?,
    );
    if opts.spec.prediction_steps == 0 && opts.spec.kind != crate::registry::ModelKind::HoldLast {
        return Err(ExpError::config("prediction_steps", "at least 1 step", 0));
    }
    let windows = WindowSpec {
        context: opts.context,
        horizon: opts.spec.prediction_steps.max(1),
        first_start: 0,
        stride: opts.stride,
        max_per_sample: None,
        encoder: Some(smg_data::FrameRange::new(0, opts.encoder_frames)),
    };
    windows.validate(tr.dims().frames)?;
    let model_dir = opts.out.join("model");
    std::fs::create_dir_all(&model_dir)
        .map_err(|e| ExpError::io("create directory", &model_dir, e))?;
    let bar = if opts.progress && std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr())
    } else {
        ProgressBar::hidden()
    };
    if let Ok(s) = ProgressStyle::with_template(
        "train {bar:30.yellow} {pos}/{len} epochs {msg} [{elapsed_precise}<{eta_precise}]",
    ) {
        bar.set_style(s);
    }
    let req = FitRequest {
        spec: &opts.spec,
        settings: Some(&opts.settings),
        train: &tr,
        valid: &va,
        windows: &windows,
        seed: opts.seed,
        dir: &model_dir,
        progress: &bar,
    };
    let fitted = registry::fit(&req);
    bar.finish_and_clear();
    let (model, fit) = fitted?;
    model.save(&model_dir)?;
    let rec = ModelRecord {
        spec: opts.spec.clone(),
        settings: Some(opts.settings.clone()),
        context: opts.context,
        encoder_frames: opts.encoder_frames,
        seed: opts.seed,
        normalisation: norm,
        params: model.num_params(),
        fit,
        trained_on: files.iter().map(|p| p.display().to_string()).collect(),
        quantities: Some(train.quantities().to_vec()),
    };
    store::write_record(&opts.out.join(MODEL_RECORD), MODEL_FORMAT, &rec)?;
    Ok(rec)
}

/// Loads a model directory written by [`train`].
pub fn load(dir: &Path) -> Result<(ModelRecord, Box<dyn TrainedModel>)> {
    let path = dir.join(MODEL_RECORD);
    let rec: ModelRecord =
        store::read_record(&path, MODEL_FORMAT)?.ok_or_else(|| ExpError::Corrupt {
            path: path.clone(),
            message: "missing: not a model directory written by `smg train`".into(),
        })?;
    let model = registry::load(&rec.spec, &dir.join("model"))?;
    Ok((rec, model))
}

/// The evaluation windows of a standalone model: its context, `horizon` steps, starts every
/// `stride` frames.
pub fn windows(rec: &ModelRecord, horizon: usize, stride: usize) -> WindowSpec {
    let ctx = registry::context_for(&rec.spec, rec.context);
    let mut w = eval::eval_spec(ctx, horizon, stride, None, rec.encoder_frames);
    // The model's burn-in is the last `ctx` of the protocol's context frames (a record with
    // a shorter context than the model reads gives windows the model then refuses).
    w.first_start = rec.context.saturating_sub(ctx);
    w
}

/// Evaluates a model directory on `data` (any units) through the suite's evaluation path.
pub fn evaluate(dir: &Path, data: &Dataset, horizon: usize, stride: usize) -> Result<EvalMetrics> {
    let (rec, model) = load(dir)?;
    check_quantities(data, rec.quantities.as_deref())?;
    let ds = to_model_units(data, &rec.normalisation)?;
    let ds = registry::eval_data(&rec.spec, &ds)?;
    // Original units² only when the state is one quantity: the MSE averages every state
    // dimension, and position and velocity (springs) have no common unit.
    let factor = if rec.normalisation.state.len() == 1 {
        rec.normalisation.squared_error_factor(0)
    } else {
        None
    };
    eval::evaluate(
        model.as_ref(),
        &ds,
        &windows(&rec, horizon, stride),
        64,
        factor,
    )
}

/// The edge-type probabilities `[E, K]` a model infers for one sample.
pub fn infer_graph(
    dir: &Path,
    data: &Dataset,
    sample: usize,
) -> Result<registry::EdgeProbabilities> {
    let (rec, model) = load(dir)?;
    check_quantities(data, rec.quantities.as_deref())?;
    let ds = to_model_units(data, &rec.normalisation)?;
    let ds = registry::eval_data(&rec.spec, &ds)?;
    check_sample(&ds, sample)?;
    let spec = windows(&rec, 1, 0);
    let fb = ds.forecast_batch(&spec, &[smg_data::ForecastWindow { sample, start: 0 }])?;
    match model.edge_probabilities(&fb.input) {
        Some(p) => Ok(p?),
        None => Err(ExpError::config(
            "--checkpoint",
            "a graph-inferring model (nri-mlp, nri-rnn)",
            rec.spec.kind.name(),
        )),
    }
}

fn check_sample(ds: &Dataset, sample: usize) -> Result<()> {
    if sample >= ds.samples() {
        return Err(ExpError::config(
            "--sample",
            format!("a sample index below {}", ds.samples()),
            sample,
        ));
    }
    Ok(())
}

/// Rolls a model out `horizon` steps after the context window that ends at frame
/// `start + context − 1` of `sample`; returns `(prediction, truth)` `[1, H, N, Ds]` in the
/// data's original units, with zeros at the sample's absent nodes.
pub fn predict(
    dir: &Path,
    data: &Dataset,
    sample: usize,
    start: usize,
    horizon: usize,
) -> Result<(StateTensor, StateTensor)> {
    let (rec, model) = load(dir)?;
    check_quantities(data, rec.quantities.as_deref())?;
    let ds = to_model_units(data, &rec.normalisation)?;
    let ds = registry::eval_data(&rec.spec, &ds)?;
    check_sample(&ds, sample)?;
    let mut spec = windows(&rec, horizon, 0);
    let shift = spec.first_start;
    spec.first_start = 0;
    spec.validate(ds.dims().frames)?;
    let start = start.checked_add(shift).ok_or_else(|| {
        ExpError::config(
            "--start",
            format!(
                "a frame index that leaves room for the window in {} frames",
                ds.dims().frames
            ),
            start,
        )
    })?;
    let fb = ds.forecast_batch(&spec, &[smg_data::ForecastWindow { sample, start }])?;
    let mut pred = model.predict(&fb.input)?;
    fb.input.check_prediction(model.name(), &pred)?;
    let mut truth = fb.target;
    rec.normalisation.denormalise_state(&mut pred.data)?;
    rec.normalisation.denormalise_state(&mut truth.data)?;
    // The raw-buffer mapping moves every value, so an absent node's 0 became the middle of the
    // training range (and a model's bias there): absent nodes are zeros again, as in the data.
    for t in [&mut pred, &mut truth] {
        let sh = t.shape;
        for (k, chunk) in t.data.chunks_exact_mut(sh.dims.max(1)).enumerate() {
            let (b, n) = (k / (sh.frames * sh.nodes).max(1), k % sh.nodes.max(1));
            if !fb.input.mask.get(b * sh.nodes + n).copied().unwrap_or(true) {
                chunk.fill(0.0);
            }
        }
    }
    Ok((pred, truth))
}
