//! What the three baselines share: training settings, tensor layouts, the roll-out loss, the
//! training task for smg-nn's loop, chunked prediction and persistence.

use std::path::{Path, PathBuf};

use faer::Mat;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use smg_autodiff::Var;
use smg_data::{
    ActionShape, ActionTensor, Dataset, ForecastInput, ForecastWindow, FrameBlock, ModelError,
    StateShape, StateTensor, Units, WindowSpec,
};
use smg_nn::{
    Checkpoint, Mode, NnError, OptimizerConfig, ParamStore, Session, StepLr, Task, TrainConfig,
    TrainReport, checkpoint,
};

use crate::error::{BaselineError, Result};

/// The training objective over a roll-out.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Loss {
    /// NRI's Gaussian negative log-likelihood with a fixed variance (thesis: σ² = 5e−5):
    /// `Σ (x̂ − x)² / (2σ²)` over predicted steps and state dims, divided by the number of
    /// present (sample, node) pairs (NRI's normalisation by batch × nodes; the constant term is
    /// dropped).
    GaussianNll {
        /// σ².
        variance: f64,
    },
    /// Mean squared error over present nodes, state dims and predicted steps (and, for the
    /// LSTM with `burn_in_loss`, its burn-in's one-step predictions too).
    Mse,
}

impl Default for Loss {
    fn default() -> Self {
        Loss::GaussianNll { variance: 5e-5 }
    }
}

/// How training (or selection) windows are cut from every sample (see
/// [`smg_data::WindowSpec`]); the context length is the model's own.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct Windows {
    /// Predicted steps per window (the thesis trains for 10).
    pub horizon: usize,
    /// Distance between window starts; 0 = one window per sample.
    pub stride: usize,
    /// First start frame.
    pub first_start: usize,
    /// At most this many windows per sample (`None`: all), chosen as
    /// [`WindowSpec::max_per_sample`] chooses them.
    #[serde(default)]
    pub max_per_sample: Option<usize>,
    /// The first frame a window predicts (`None`: no bound): windows start at
    /// `max(first_start, first_prediction − context)` for a model of `context` frames, so
    /// that models of different context lengths predict the same frames. The experiment
    /// suite and `smg train` set it to the protocol's context (`--context`), so that with the
    /// same `stride` and `max_per_sample` every family — LINEAR and the MLP with their 6
    /// frames, the LSTM with its 50, the NRI models — trains on the same predicted frames.
    #[serde(default)]
    pub first_prediction: Option<usize>,
}

impl Default for Windows {
    fn default() -> Self {
        Self {
            horizon: 10,
            stride: 1,
            first_start: 0,
            max_per_sample: None,
            first_prediction: None,
        }
    }
}

impl Windows {
    /// The window spec for a model that needs `context` ground-truth frames (starting at
    /// `first_prediction − context` when that is later than `first_start`).
    pub fn spec(&self, context: usize) -> WindowSpec {
        let first_start = self.first_prediction.map_or(self.first_start, |p| {
            self.first_start.max(p.saturating_sub(context))
        });
        WindowSpec {
            context,
            horizon: self.horizon,
            first_start,
            stride: self.stride,
            max_per_sample: self.max_per_sample,
            encoder: None,
        }
    }
}

/// Settings of gradient training through the multi-step roll-out (defaults: the thesis' /
/// NRI's: Adam 5e−4, batch 32, learning rate halved every 200 epochs, 10 prediction steps,
/// Gaussian NLL with σ² = 5e−5, early stopping).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainSettings {
    /// Maximum number of epochs.
    pub epochs: usize,
    /// Windows per mini-batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam L2 weight decay.
    pub weight_decay: f64,
    /// Step decay of the learning rate per epoch.
    pub step_lr: Option<StepLr>,
    /// Global gradient-norm clipping.
    pub clip_norm: Option<f64>,
    /// Stop after this many epochs without a validation improvement (default 5, the thesis
    /// code's).
    pub patience: Option<usize>,
    /// Seed of initialisation, shuffling and dropout.
    pub seed: u64,
    /// Training and validation windows.
    pub windows: Windows,
    /// The objective.
    pub loss: Loss,
    /// Split every mini-batch into this many shards trained in parallel (smg-nn's
    /// `train_sharded`; 1 = sequential). Results depend on `shards`, never on the thread count;
    /// shards are weighted by their number of windows, so with absent nodes the loss weights
    /// differ slightly from the unsharded loss.
    pub shards: usize,
}

impl Default for TrainSettings {
    fn default() -> Self {
        Self {
            epochs: 200,
            batch_size: 32,
            lr: 5e-4,
            weight_decay: 0.0,
            step_lr: Some(StepLr {
                step_size: 200,
                gamma: 0.5,
            }),
            clip_norm: None,
            patience: Some(5),
            seed: 0,
            windows: Windows::default(),
            loss: Loss::default(),
            shards: 1,
        }
    }
}

impl TrainSettings {
    pub(crate) fn validate(&self, field: &'static str) -> Result<()> {
        // The full path of a field of these settings (`mlp.train.shards`), for the message.
        let at = |leaf: &'static str| -> &'static str {
            match (field, leaf) {
                ("mlp.train", "windows.horizon") => "mlp.train.windows.horizon",
                ("mlp.train", "shards") => "mlp.train.shards",
                ("mlp.train", "loss") => "mlp.train.loss.GaussianNll.variance",
                ("lstm.train", "windows.horizon") => "lstm.train.windows.horizon",
                ("lstm.train", "shards") => "lstm.train.shards",
                ("lstm.train", "loss") => "lstm.train.loss.GaussianNll.variance",
                ("linear.refine", "windows.horizon") => "linear.refine.windows.horizon",
                ("linear.refine", "shards") => "linear.refine.shards",
                ("linear.refine", "loss") => "linear.refine.loss.GaussianNll.variance",
                _ => field,
            }
        };
        if self.windows.horizon == 0 {
            return Err(config(at("windows.horizon"), 0, "at least 1"));
        }
        if self.shards == 0 {
            return Err(config(at("shards"), 0, "at least 1"));
        }
        if let Loss::GaussianNll { variance } = self.loss
            && !(variance > 0.0 && variance.is_finite())
        {
            return Err(config(
                at("loss"),
                variance,
                "a positive finite NLL variance",
            ));
        }
        Ok(())
    }
}

/// Run-time options of a fit that are not part of the model's configuration.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FitOptions {
    /// Checkpoint written after every epoch; an existing one is resumed (bit-identically).
    pub checkpoint: Option<PathBuf>,
    /// Stop after this many epochs of this call (resume later from the checkpoint).
    pub max_epochs_this_run: Option<usize>,
    /// Progress bar on stderr (drawn only on a terminal).
    pub progress: bool,
}

/// The data dimensions a model is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelDims {
    /// N, nodes per sample.
    pub nodes: usize,
    /// Ds, state dims per node.
    pub state_dims: usize,
    /// F, action dims per frame (0 = no actions).
    pub action_dims: usize,
}

/// Refuses any of `sizes` above [`smg_nn::MAX_DIM`], naming its field: the products that
/// size a model's layers then cannot overflow.
pub(crate) fn check_sizes(sizes: &[(&'static str, usize)]) -> Result<()> {
    match sizes.iter().find(|(_, v)| *v > smg_nn::MAX_DIM) {
        Some(&(field, v)) => Err(config(field, v, "at most 2^20 (smg_nn::MAX_DIM)")),
        None => Ok(()),
    }
}

impl ModelDims {
    /// Checks each size against [`smg_nn::MAX_DIM`], and that there is a node and a state
    /// dimension to predict (a model of none was built with no parameters).
    pub(crate) fn validate(&self) -> Result<()> {
        for (field, v) in [
            ("dims.nodes", self.nodes),
            ("dims.state_dims", self.state_dims),
        ] {
            if v == 0 {
                return Err(config(field, 0, "at least 1"));
            }
        }
        check_sizes(&[
            ("dims.nodes", self.nodes),
            ("dims.state_dims", self.state_dims),
            ("dims.action_dims", self.action_dims),
        ])
    }

    /// The dimensions of a data set.
    pub fn of(ds: &Dataset) -> Self {
        let d = ds.dims();
        Self {
            nodes: d.nodes,
            state_dims: d.state_dims,
            action_dims: d.action_dims,
        }
    }
}

/// One candidate of the LINEAR ridge search.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RidgeCandidate {
    /// The ridge λ.
    pub ridge: f64,
    /// Validation roll-out MSE (`None`: the system was not positive definite).
    pub valid_mse: Option<f64>,
}

/// What the closed-form LINEAR fit did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RidgeReport {
    /// One-step transitions in the least-squares problem.
    pub rows: usize,
    /// Every candidate with its validation error.
    pub candidates: Vec<RidgeCandidate>,
    /// The ridge chosen (lowest validation roll-out MSE).
    pub chosen: f64,
    /// Its validation roll-out MSE.
    pub chosen_valid_mse: f64,
}

/// What a fit did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// The closed-form ridge search (LINEAR only).
    pub ridge: Option<RidgeReport>,
    /// The gradient training (MLP, LSTM, refined LINEAR).
    pub train: Option<TrainReport>,
    /// LINEAR with refinement: whether the refined parameters were kept (`false`: the
    /// closed-form solution had the lower validation roll-out MSE and was restored); `None`
    /// without refinement or while it is unfinished (a run stopped by `max_epochs_this_run`:
    /// the model holds the last epoch's parameters until the training is resumed to its end).
    pub refinement_kept: Option<bool>,
    /// Training windows (or least-squares rows for an unrefined LINEAR).
    pub train_windows: usize,
    /// Validation windows.
    pub valid_windows: usize,
    /// Trainable parameters.
    pub num_params: usize,
    /// Wall-clock seconds of the fit.
    pub seconds: f64,
}

/// A fitted model and what its fit did.
#[derive(Debug)]
pub struct Trained<M> {
    /// The model (a [`smg_data::ForwardModel`]).
    pub model: M,
    /// The fit's report.
    pub report: FitReport,
}

pub(crate) fn config(
    field: &'static str,
    value: impl ToString,
    expected: impl Into<String>,
) -> BaselineError {
    BaselineError::Config {
        field,
        value: value.to_string(),
        expected: expected.into(),
    }
}

/// Checks that a training and a validation set can be used together; returns their dims.
pub(crate) fn check_sets(train: &Dataset, valid: &Dataset) -> Result<ModelDims> {
    let (a, b) = (ModelDims::of(train), ModelDims::of(valid));
    let inc = |what, e: usize, f: usize| BaselineError::Incompatible {
        what,
        expected: e.to_string(),
        found: f.to_string(),
    };
    if a.nodes != b.nodes {
        return Err(inc("validation set nodes", a.nodes, b.nodes));
    }
    if a.state_dims != b.state_dims {
        return Err(inc("validation set state dims", a.state_dims, b.state_dims));
    }
    if a.action_dims != b.action_dims {
        return Err(inc(
            "validation set action dims",
            a.action_dims,
            b.action_dims,
        ));
    }
    if train.units() != valid.units() {
        return Err(BaselineError::Incompatible {
            what: "validation set units",
            expected: train.units().as_str().into(),
            found: valid.units().as_str().into(),
        });
    }
    Ok(a)
}

/// Column layouts of a frame on the tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Layout {
    /// One column per sample: `(n·Ds + d, b)`, matrix `N·Ds × B`.
    Flat,
    /// One column per node of a sample: `(d, b·N + n)`, matrix `Ds × B·N`.
    Nodes,
}

impl Layout {
    pub(crate) fn shape(self, b: usize, n: usize, ds: usize) -> (usize, usize) {
        match self {
            Layout::Flat => (n * ds, b),
            Layout::Nodes => (ds, b * n),
        }
    }

    /// Frame `t` of `st` in this layout, zero at absent nodes.
    pub(crate) fn frame(self, st: &StateTensor, t: usize, mask: &[bool]) -> Mat<f32> {
        let sh = st.shape;
        let (r, c) = self.shape(sh.batch, sh.nodes, sh.dims);
        let mut m = Mat::zeros(r, c);
        for b in 0..sh.batch {
            for n in 0..sh.nodes {
                if !mask[b * sh.nodes + n] {
                    continue;
                }
                for (d, &v) in st.at(b, t, n).iter().enumerate() {
                    let (i, j) = self.index(b, n, d, sh.nodes, sh.dims);
                    m[(i, j)] = v;
                }
            }
        }
        m
    }

    /// 1 at present nodes, 0 at absent ones.
    pub(crate) fn mask(self, batch: usize, nodes: usize, dims: usize, mask: &[bool]) -> Mat<f32> {
        let (r, c) = self.shape(batch, nodes, dims);
        let mut m = Mat::zeros(r, c);
        for b in 0..batch {
            for n in 0..nodes {
                if mask[b * nodes + n] {
                    for d in 0..dims {
                        let (i, j) = self.index(b, n, d, nodes, dims);
                        m[(i, j)] = 1.0;
                    }
                }
            }
        }
        m
    }

    fn index(self, b: usize, n: usize, d: usize, nodes: usize, dims: usize) -> (usize, usize) {
        match self {
            Layout::Flat => (n * dims + d, b),
            Layout::Nodes => (d, b * nodes + n),
        }
    }

    /// Writes `m` (this layout, `bs` samples) as frame `t` of items `b0 … b0+bs−1` of `out`.
    pub(crate) fn store(self, m: &Mat<f32>, out: &mut StateTensor, b0: usize, t: usize) {
        let (nodes, dims) = (out.shape.nodes, out.shape.dims);
        let bs = match self {
            Layout::Flat => m.ncols(),
            Layout::Nodes => m.ncols() / nodes.max(1),
        };
        for b in 0..bs {
            for n in 0..nodes {
                let dst = out.at_mut(b0 + b, t, n);
                for (d, v) in dst.iter_mut().enumerate() {
                    let (i, j) = self.index(b, n, d, nodes, dims);
                    *v = m[(i, j)];
                }
            }
        }
    }
}

/// Action `a(j)` of the combined action sequence of a window: for `j < C−1` the context action
/// of frame `s+j`, for `j ≥ C−1` the step action `j−(C−1)` (so step h is driven by
/// `step_actions[h]`, exactly as the contract says). `F × B`.
pub(crate) fn action_at(input: &ForecastInput, j: usize) -> Mat<f32> {
    let (b, f, c) = (input.batch(), input.action_dims(), input.context_len());
    Mat::from_fn(f, b, |i, k| {
        if j + 1 >= c {
            input.step_actions.at(k, j + 1 - c)[i]
        } else {
            input.context.actions.at(k, j)[i]
        }
    })
}

/// The tape values of one roll-out.
pub(crate) struct Rollout {
    /// Predictions of the H future frames, in the net's layout.
    pub steps: Vec<Var>,
    /// One-step predictions of context frames made during a burn-in: `(context frame, value)`.
    pub burn_in: Vec<(usize, Var)>,
}

/// A network that rolls out on its own predictions (implemented by the three baselines).
pub(crate) trait RolloutNet {
    /// The model's report name.
    fn name(&self) -> &str;
    /// The layout of its predictions.
    fn layout(&self) -> Layout;
    /// Context frames it needs in training windows.
    fn train_context(&self) -> usize;
    /// Records the roll-out on the session's tape.
    fn rollout(&self, s: &mut Session<f32>, p: &ParamStore<f32>, input: &ForecastInput) -> Rollout;
    /// The H predicted frames as values (evaluation mode). Nets with long recurrences
    /// override it to keep the tape short.
    fn predict_values(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        input: &ForecastInput,
    ) -> Vec<Mat<f32>> {
        let r = self.rollout(s, p, input);
        r.steps.iter().map(|&v| s.tape.value(v).clone()).collect()
    }
}

/// The training objective of a roll-out against `target` (and, with `burn_in_loss`, of the
/// burn-in's one-step predictions against the context).
pub(crate) fn rollout_loss(
    s: &mut Session<f32>,
    layout: Layout,
    roll: &Rollout,
    input: &ForecastInput,
    target: &StateTensor,
    loss: Loss,
    burn_in_loss: bool,
) -> Var {
    let (b, n, ds) = (input.batch(), input.nodes(), input.state_dims());
    let mask = layout.mask(b, n, ds, &input.mask);
    let present = input.mask.iter().filter(|&&m| m).count().max(1);
    let mut total: Option<Var> = None;
    let mut terms = 0usize;
    let mut add_term = |s: &mut Session<f32>, pred: Var, t: Mat<f32>| {
        let t = s.tape.constant(t);
        let d = s.tape.sub(pred, t);
        let d = s.tape.mul_mask(d, &mask);
        let sq = s.tape.square(d);
        let sum = s.tape.sum(sq);
        total = Some(match total {
            None => sum,
            Some(a) => s.tape.add(a, sum),
        });
        terms += 1;
    };
    for (h, &v) in roll.steps.iter().enumerate() {
        add_term(s, v, layout.frame(target, h, &input.mask));
    }
    if burn_in_loss {
        for &(t, v) in &roll.burn_in {
            add_term(s, v, layout.frame(&input.context.state, t, &input.mask));
        }
    }
    let total = match total {
        Some(t) => t,
        None => s.tape.full(1, 1, 0.0),
    };
    let scale = match loss {
        Loss::GaussianNll { variance } => 1.0 / (2.0 * variance * present as f64),
        Loss::Mse => 1.0 / (present * ds * terms.max(1)) as f64,
    };
    s.tape.scale(total, scale as f32)
}

/// Items `b0 .. b1` of a batch (encoder and edges dropped: the baselines do not use them).
pub(crate) fn sub_input(input: &ForecastInput, b0: usize, b1: usize) -> ForecastInput {
    let cs = input.context.state.shape;
    let ca = input.context.actions.shape;
    let sa = input.step_actions.shape;
    let bs = b1 - b0;
    let st = |t: &StateTensor| {
        let per = t.shape.frames * t.shape.nodes * t.shape.dims;
        StateTensor {
            shape: StateShape {
                batch: bs,
                ..t.shape
            },
            data: t.data[b0 * per..b1 * per].to_vec(),
        }
    };
    let ac = |t: &ActionTensor, sh: ActionShape| {
        let per = sh.frames * sh.dims;
        ActionTensor {
            shape: ActionShape { batch: bs, ..sh },
            data: t.data[b0 * per..b1 * per].to_vec(),
        }
    };
    ForecastInput {
        context: FrameBlock {
            state: st(&input.context.state),
            actions: ac(&input.context.actions, ca),
        },
        step_actions: ac(&input.step_actions, sa),
        mask: input.mask[b0 * cs.nodes..b1 * cs.nodes].to_vec(),
        encoder: None,
        edges: None,
        units: input.units,
    }
}

/// Checks the parts of an input every baseline needs.
pub(crate) fn check_common(
    name: &str,
    dims: ModelDims,
    units: Units,
    input: &ForecastInput,
) -> Result<(), ModelError> {
    input.validate()?;
    let unsupported = |reason: String| ModelError::Unsupported {
        model: name.to_string(),
        reason,
    };
    if input.state_dims() != dims.state_dims {
        return Err(unsupported(format!(
            "state dims: trained for Ds = {}, input has {}",
            dims.state_dims,
            input.state_dims()
        )));
    }
    if input.action_dims() != dims.action_dims {
        return Err(unsupported(format!(
            "action dims: trained for F = {}, input has {}",
            dims.action_dims,
            input.action_dims()
        )));
    }
    if input.units != units {
        return Err(unsupported(format!(
            "units: trained in {} units, input is in {} units",
            units.as_str(),
            input.units.as_str()
        )));
    }
    Ok(())
}

/// Predicts in chunks of at most `chunk` batch items (bounded memory), in evaluation mode.
pub(crate) fn predict_chunked<R: RolloutNet>(
    net: &R,
    store: &ParamStore<f32>,
    input: &ForecastInput,
    chunk: usize,
) -> Result<StateTensor, ModelError> {
    let mut out = StateTensor::zeros(input.prediction_shape());
    let mut s = Session::<f32>::new();
    let b = input.batch();
    let layout = net.layout();
    let mut b0 = 0;
    while b0 < b {
        let b1 = (b0 + chunk.max(1)).min(b);
        let part = sub_input(input, b0, b1);
        s.begin(Mode::Eval, 0);
        let vals = net.predict_values(&mut s, store, &part);
        for (h, m) in vals.iter().enumerate() {
            layout.store(m, &mut out, b0, h);
        }
        b0 = b1;
    }
    input.check_prediction(net.name(), &out)?;
    Ok(out)
}

/// Mean squared error of a net's roll-outs over present nodes, dims and steps, on `windows`
/// of `ds`, evaluated in chunks.
pub(crate) fn rollout_mse<R: RolloutNet>(
    net: &R,
    store: &ParamStore<f32>,
    s: &mut Session<f32>,
    ds: &Dataset,
    spec: &WindowSpec,
    windows: &[ForecastWindow],
    chunk: usize,
) -> Result<f64> {
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for ws in windows.chunks(chunk.max(1)) {
        let fb = ds.forecast_batch(spec, ws)?;
        s.begin(Mode::Eval, 0);
        let vals = net.predict_values(s, store, &fb.input);
        let layout = net.layout();
        let (b, n, d) = (fb.input.batch(), fb.input.nodes(), fb.input.state_dims());
        let mask = layout.mask(b, n, d, &fb.input.mask);
        for (h, m) in vals.iter().enumerate() {
            let t = layout.frame(&fb.target, h, &fb.input.mask);
            for j in 0..m.ncols() {
                for i in 0..m.nrows() {
                    if mask[(i, j)] != 0.0 {
                        let e = f64::from(m[(i, j)] - t[(i, j)]);
                        sum += e * e;
                        count += 1;
                    }
                }
            }
        }
    }
    if count == 0 {
        return Err(config(
            "validation windows",
            windows.len(),
            "at least one window with a present node",
        ));
    }
    Ok(sum / count as f64)
}

/// smg-nn's [`Task`] for a roll-out trained net.
pub(crate) struct RolloutTask<'a, R: RolloutNet> {
    pub net: &'a R,
    pub train: &'a Dataset,
    pub valid: &'a Dataset,
    pub spec: WindowSpec,
    pub train_windows: Vec<ForecastWindow>,
    pub valid_windows: Vec<ForecastWindow>,
    pub loss: Loss,
    pub burn_in_loss: bool,
    pub chunk: usize,
}

impl<R: RolloutNet> Task for RolloutTask<'_, R> {
    fn num_train(&self) -> usize {
        self.train_windows.len()
    }

    fn train_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        batch: &[usize],
    ) -> Result<Var, NnError> {
        let ws: Vec<ForecastWindow> = batch.iter().map(|&i| self.train_windows[i]).collect();
        let fb = self
            .train
            .forecast_batch(&self.spec, &ws)
            .map_err(|e| NnError::Task(e.to_string()))?;
        let roll = self.net.rollout(s, p, &fb.input);
        Ok(rollout_loss(
            s,
            self.net.layout(),
            &roll,
            &fb.input,
            &fb.target,
            self.loss,
            self.burn_in_loss,
        ))
    }

    fn valid_loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>) -> Result<f64, NnError> {
        rollout_mse(
            self.net,
            p,
            s,
            self.valid,
            &self.spec,
            &self.valid_windows,
            self.chunk,
        )
        .map_err(|e| NnError::Task(e.to_string()))
    }
}

/// Trains `store` through the roll-out with smg-nn's loop.
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_rollout<R: RolloutNet + Sync>(
    net: &R,
    store: &mut ParamStore<f32>,
    train: &Dataset,
    valid: &Dataset,
    settings: &TrainSettings,
    burn_in_loss: bool,
    opts: &FitOptions,
    arch_hash: u64,
    chunk: usize,
) -> Result<(TrainReport, usize, usize)> {
    let spec = settings.windows.spec(net.train_context());
    let train_windows = spec.windows(train)?;
    let valid_windows = spec.windows(valid)?;
    let task = RolloutTask {
        net,
        train,
        valid,
        spec,
        train_windows,
        valid_windows,
        loss: settings.loss,
        burn_in_loss,
        chunk,
    };
    let cfg = TrainConfig {
        epochs: settings.epochs,
        batch_size: settings.batch_size,
        seed: settings.seed,
        patience: settings.patience,
        optimizer: OptimizerConfig::Adam {
            lr: settings.lr,
            weight_decay: settings.weight_decay,
        },
        step_lr: settings.step_lr,
        clip_norm: settings.clip_norm,
        checkpoint: opts.checkpoint.clone(),
        max_epochs_this_run: opts.max_epochs_this_run,
        progress: opts.progress,
    };
    let report = smg_nn::train_sharded(&task, store, &cfg, arch_hash, settings.shards)?;
    Ok((report, task.train_windows.len(), task.valid_windows.len()))
}

/// Version of the saved-model directory layout.
pub const SAVE_FORMAT: u32 = 1;
/// File holding the configuration of a saved model.
pub const MODEL_FILE: &str = "model.json";
/// File holding the weights of a saved model (an smg-nn checkpoint).
pub const WEIGHTS_FILE: &str = "weights.ckpt";

#[derive(Serialize, Deserialize)]
struct SavedMeta<C> {
    format: u32,
    kind: String,
    config: C,
    dims: ModelDims,
    units: Units,
}

/// Writes `dir/model.json` (kind, configuration, dims, units) and `dir/weights.ckpt`.
pub(crate) fn save_model<C: Serialize>(
    dir: &Path,
    kind: &str,
    config: &C,
    dims: ModelDims,
    units: Units,
    store: &ParamStore<f32>,
    arch_hash: u64,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| BaselineError::Io {
        path: dir.to_path_buf(),
        message: e.to_string(),
    })?;
    let meta = SavedMeta {
        format: SAVE_FORMAT,
        kind: kind.to_string(),
        config,
        dims,
        units,
    };
    let path = dir.join(MODEL_FILE);
    let json = serde_json::to_string_pretty(&meta).map_err(|e| BaselineError::Io {
        path: path.clone(),
        message: e.to_string(),
    })?;
    // Weights first: a model.json never points at missing weights of another model.
    Checkpoint::of_store(store, 0, None).save(&dir.join(WEIGHTS_FILE), arch_hash)?;
    smg_nn::write_atomic(&path, json.as_bytes())?;
    Ok(())
}

/// The `kind` recorded in `dir/model.json`.
pub(crate) fn saved_kind(dir: &Path) -> Result<String> {
    let path = dir.join(MODEL_FILE);
    let io = |message: String| BaselineError::Io {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| io(e.to_string()))?;
    let head: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| io(format!("invalid JSON: {e}")))?;
    Ok(head
        .get("kind")
        .and_then(|k| k.as_str())
        .unwrap_or("")
        .to_string())
}

/// Reads `dir/model.json`, checking format and kind.
pub(crate) fn load_meta<C: DeserializeOwned>(
    dir: &Path,
    kind: &str,
) -> Result<(C, ModelDims, Units)> {
    let path = dir.join(MODEL_FILE);
    let io = |message: String| BaselineError::Io {
        path: path.clone(),
        message,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| io(e.to_string()))?;
    let head: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| io(format!("invalid JSON: {e}")))?;
    let found_kind = head.get("kind").and_then(|k| k.as_str()).unwrap_or("");
    if found_kind != kind {
        return Err(BaselineError::WrongKind {
            path: path.clone(),
            expected: kind.to_string(),
            found: found_kind.to_string(),
        });
    }
    let format = head.get("format").and_then(|f| f.as_u64());
    if format != Some(u64::from(SAVE_FORMAT)) {
        return Err(io(format!(
            "saved-model format {format:?}, this build reads {SAVE_FORMAT}"
        )));
    }
    let meta: SavedMeta<C> =
        serde_json::from_value(head).map_err(|e| io(format!("invalid model file: {e}")))?;
    Ok((meta.config, meta.dims, meta.units))
}

/// Loads `dir/weights.ckpt` into `store` (architecture hash and every tensor checked).
pub(crate) fn load_weights(dir: &Path, store: &mut ParamStore<f32>, arch_hash: u64) -> Result<()> {
    let path = dir.join(WEIGHTS_FILE);
    let ck = Checkpoint::load(&path, arch_hash)?;
    checkpoint::restore(store, &ck.tensors, &path)?;
    Ok(())
}
