//! Training an NRI model on data sets.

use serde::{Deserialize, Serialize};
use smg_autodiff::Var;
use smg_data::{Dataset, ForecastWindow, WindowSpec};
use smg_nn::{EpochEnd, Mode, NnError, ParamStore, Session, Task, TrainConfig, TrainReport};

use crate::config::{NriConfig, Supervision};
use crate::error::GnnError;
use crate::model::{Nri, NriDims};

/// How an NRI model is trained: the model, the windows of each sample, the optimisation.
///
/// Every training example is one window of a sample: the encoder sees the fixed frames
/// `encoder` of the sample (thesis: frames 0–49), the decoder gets `context` ground-truth frames
/// (its burn-in; only the last one matters for the Markovian MLP decoder) and predicts
/// `prediction_steps` frames by rolling out on its own predictions with the known actions.
/// Windows start at `first_start` and every `stride` frames (`0` = one window per sample).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NriTrainConfig {
    /// The model.
    pub model: NriConfig,
    /// First encoder frame of every sample.
    pub encoder_start: usize,
    /// Number of encoder frames.
    pub encoder_frames: usize,
    /// Ground-truth frames given to the decoder before it predicts.
    pub context: usize,
    /// Frames predicted in training.
    pub prediction_steps: usize,
    /// Start of the first decoder window.
    pub first_start: usize,
    /// Distance between window starts (0 = one per sample).
    pub stride: usize,
    /// At most this many windows per sample.
    pub max_windows_per_sample: Option<usize>,
    /// Batches of whole samples: `train.batch_size` counts samples, each bringing all its
    /// windows, instead of windows drawn independently. The windows of a sample share its
    /// encoder frames, so the encoder then runs once per sample rather than once per window
    /// (with W windows per sample, W times less encoder work; the loss is the same function —
    /// see `EncoderGroups` in the model). The reference NRI trains this way: one encoding per
    /// trajectory, decoded with teacher forcing restarted every `prediction_steps`. The shared
    /// encoding needs a deterministic encoder: with encoder dropout
    /// ([`NriConfig::encoder_dropout_p`] > 0, e.g. the thesis' supervised encoder's 0.5) each
    /// window is still encoded on its own (its own dropout mask), so only the batching changes.
    pub group_by_sample: bool,
    /// Optimisation (epochs, batch size, Adam, StepLR, early stopping, checkpoint path).
    pub train: TrainConfig,
}

impl Default for NriTrainConfig {
    fn default() -> Self {
        Self {
            model: NriConfig::default(),
            encoder_start: 0,
            encoder_frames: 50,
            context: 5,
            prediction_steps: 10,
            first_start: 0,
            stride: 5,
            max_windows_per_sample: None,
            group_by_sample: false,
            train: TrainConfig {
                epochs: 220,
                batch_size: 32,
                patience: Some(5),
                step_lr: smg_nn::StepLr::new(100, 0.5).ok(),
                ..TrainConfig::default()
            },
        }
    }
}

impl NriTrainConfig {
    /// The window specification of the decoder windows (with the encoder frames).
    pub fn window_spec(&self) -> WindowSpec {
        WindowSpec {
            context: self.context,
            horizon: self.prediction_steps,
            first_start: self.first_start,
            stride: self.stride,
            max_per_sample: self.max_windows_per_sample,
            encoder: Some(smg_data::FrameRange::new(
                self.encoder_start,
                self.encoder_frames,
            )),
        }
    }
}

/// The training task: windows of a training and a validation set.
struct NriTask<'a> {
    model: &'a Nri,
    spec: WindowSpec,
    train: &'a Dataset,
    valid: &'a Dataset,
    train_windows: Vec<ForecastWindow>,
    /// Training items as ranges of `train_windows`: one window each, or (grouped by sample)
    /// all windows of one sample.
    train_items: Vec<std::ops::Range<usize>>,
    valid_windows: Vec<ForecastWindow>,
    batch_size: usize,
    on_epoch: Option<&'a EpochObserver<'a>>,
}

/// A per-epoch observer for [`fit_with`]: called with the model holding the epoch's
/// parameters and the epoch's summary.
pub type EpochObserver<'a> = dyn Fn(&Nri, &EpochEnd<'_>) + Sync + 'a;

fn task_err(e: impl std::fmt::Display) -> NnError {
    NnError::Task(e.to_string())
}

impl NriTask<'_> {
    fn batch_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        ds: &Dataset,
        windows: &[ForecastWindow],
    ) -> Result<(Var, f64, f64), NnError> {
        let fb = ds.forecast_batch(&self.spec, windows).map_err(task_err)?;
        let prepared = self
            .model
            .prepare::<f32>(&fb.input, Some(&fb.target))
            .map_err(task_err)?;
        let l = self.model.loss(s, p, &prepared).map_err(task_err)?;
        Ok((l.total, l.nll, l.ce))
    }
}

impl Task for NriTask<'_> {
    fn num_train(&self) -> usize {
        self.train_items.len()
    }

    fn train_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        batch: &[usize],
    ) -> Result<Var, NnError> {
        let windows: Vec<ForecastWindow> = batch
            .iter()
            .flat_map(|&i| {
                self.train_windows[self.train_items[i].clone()]
                    .iter()
                    .copied()
            })
            .collect();
        Ok(self.batch_loss(s, p, self.train, &windows)?.0)
    }

    /// Validation: the decoder's NLL, averaged over windows — on the encoder's argmax graph
    /// for an unsupervised model, on the ground-truth graph for a supervised one (as it
    /// decodes; its encoder's cross-entropy does not enter the model selection, which is
    /// about prediction) — or the cross-entropy for an encoder-only model.
    fn valid_loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>) -> Result<f64, NnError> {
        let mut total = 0.0;
        for chunk in self.valid_windows.chunks(self.batch_size.max(1)) {
            s.begin(Mode::Eval, 0);
            let (_, nll, ce) = self.batch_loss(s, p, self.valid, chunk)?;
            let v = if self.model.config.supervision == Supervision::EncoderOnly {
                ce
            } else {
                nll
            };
            total += v * chunk.len() as f64;
        }
        Ok(total / self.valid_windows.len().max(1) as f64)
    }

    fn on_epoch_end(&self, end: &EpochEnd<'_>) {
        if let Some(f) = self.on_epoch {
            let mut m = self.model.clone();
            m.store = end.params.clone();
            f(&m, end);
        }
    }
}

/// Builds an NRI model for the data's dimensions and trains it on `train`, selecting the
/// epoch with the best loss on `valid`. Both sets should be normalised with the training
/// set's statistics (as every smg model is trained). Returns the trained model (best epoch)
/// and the training report.
///
/// # Errors
/// [`GnnError`] for an invalid configuration (naming the field), data sets whose dimensions,
/// units or edges do not fit the configuration (e.g. a supervised variant on data without
/// ground-truth edges), a checkpoint directory that cannot be written or holds another
/// training, and a training that fails (a non-finite loss names epoch and batch).
pub fn fit(
    train: &Dataset,
    valid: &Dataset,
    cfg: &NriTrainConfig,
) -> Result<(Nri, TrainReport), GnnError> {
    fit_impl(train, valid, cfg, None)
}

/// [`fit`], calling `on_epoch` after every epoch with a model holding that epoch's parameters
/// — to log progress or validation metrics such as edge accuracy. The observer only reads:
/// the trained model is the same as [`fit`]'s.
///
/// # Errors
/// As [`fit`].
pub fn fit_with(
    train: &Dataset,
    valid: &Dataset,
    cfg: &NriTrainConfig,
    on_epoch: &EpochObserver<'_>,
) -> Result<(Nri, TrainReport), GnnError> {
    fit_impl(train, valid, cfg, Some(on_epoch))
}

/// Every sample a window comes from must have at least two present nodes: a sample without
/// an edge has nothing for an NRI to learn from (an all-zero sample of an imported `.npy`
/// file is all absent, for instance), and a batch of such samples would contribute no batch
/// statistics and no loss. Refusing it names the sample instead of training on nothing.
fn check_graphs(name: &str, ds: &Dataset, windows: &[ForecastWindow]) -> Result<(), GnnError> {
    let mut last = None;
    for w in windows {
        if last == Some(w.sample) {
            continue;
        }
        last = Some(w.sample);
        let present = ds.present_nodes(w.sample);
        if present < 2 {
            return Err(GnnError::Data(format!(
                "sample {} of the {name} set has {present} present node(s) of {}; NRI training \
                 needs at least 2 per sample (drop the sample or mark its nodes present)",
                w.sample,
                ds.dims().nodes
            )));
        }
    }
    Ok(())
}

fn fit_impl(
    train: &Dataset,
    valid: &Dataset,
    cfg: &NriTrainConfig,
    on_epoch: Option<&EpochObserver<'_>>,
) -> Result<(Nri, TrainReport), GnnError> {
    let d = train.dims();
    let v = valid.dims();
    if (d.nodes, d.state_dims, d.action_dims) != (v.nodes, v.state_dims, v.action_dims) {
        return Err(GnnError::Data(format!(
            "training and validation sets differ: {} nodes × {} state dims × {} actions vs {} × {} × {}",
            d.nodes, d.state_dims, d.action_dims, v.nodes, v.state_dims, v.action_dims
        )));
    }
    if train.units() != valid.units() {
        // the validation loss (and the best epoch chosen by it) would be in other units
        return Err(GnnError::Data(format!(
            "training set in {} units, validation set in {}: both must be in the same",
            train.units().as_str(),
            valid.units().as_str()
        )));
    }
    if cfg.model.supervision != Supervision::Unsupervised
        && (train.edges().is_none() || valid.edges().is_none())
    {
        return Err(GnnError::Data(
            "supervised training needs ground-truth edges in both data sets".into(),
        ));
    }
    let spec = cfg.window_spec();
    let train_windows = spec.windows(train)?;
    let valid_windows = spec.windows(valid)?;
    let train_items = if cfg.group_by_sample {
        group_ranges(&train_windows)
    } else {
        (0..train_windows.len()).map(|i| i..i + 1).collect()
    };
    if valid_windows.is_empty() {
        return Err(GnnError::Data("the validation set has no windows".into()));
    }
    for (name, ds, windows) in [
        ("training", train, &train_windows),
        ("validation", valid, &valid_windows),
    ] {
        check_graphs(name, ds, windows)?;
    }
    let dims = NriDims {
        state_dims: d.state_dims,
        action_dims: d.action_dims,
        encoder_frames: cfg.encoder_frames,
    };
    let mut model = Nri::new(cfg.model.clone(), dims)?;
    let mut store = model.store.clone();
    // A checkpoint holds this training: the model and the windows it trains on (another
    // context, prediction step, encoder start, window placement or grouping with the same
    // number of examples resumed silently and mixed two set-ups; smg-nn checks the count).
    let windows = serde_json::to_string(&(
        cfg.encoder_start,
        cfg.context,
        cfg.prediction_steps,
        cfg.first_start,
        cfg.stride,
        cfg.max_windows_per_sample,
        cfg.group_by_sample,
    ))
    .unwrap_or_default();
    let arch = smg_nn::architecture_hash(
        &format!("{:016x} windows {windows}", model.arch_hash()),
        &model.store,
    );
    let report = {
        let task = NriTask {
            model: &model,
            spec,
            train,
            valid,
            train_windows,
            train_items,
            valid_windows,
            batch_size: cfg.train.batch_size,
            on_epoch,
        };
        smg_nn::train_sharded(&task, &mut store, &cfg.train, arch, cfg.model.batch_shards)?
    };
    model.store = store;
    model.units = Some(train.units());
    Ok((model, report))
}

/// Ranges of consecutive windows of the same sample.
fn group_ranges(windows: &[ForecastWindow]) -> Vec<std::ops::Range<usize>> {
    let mut out: Vec<std::ops::Range<usize>> = Vec::new();
    for (i, w) in windows.iter().enumerate() {
        match out.last_mut() {
            Some(r) if windows[r.start].sample == w.sample => r.end = i + 1,
            _ => out.push(i..i + 1),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_grouped_by_consecutive_sample() {
        let w = |sample, start| ForecastWindow { sample, start };
        let ws = [w(0, 0), w(0, 5), w(2, 0), w(3, 0), w(3, 5), w(3, 10)];
        assert_eq!(group_ranges(&ws), vec![0..2, 2..3, 3..6]);
        assert!(group_ranges(&[]).is_empty());
    }
}
