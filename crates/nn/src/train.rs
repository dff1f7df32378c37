//! A generic, resumable, deterministic training loop.

use std::io::IsTerminal;
use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{Gradients, Var};

use crate::checkpoint::{self, Checkpoint, ResumeSettings, TrainState};
use crate::error::NnError;
use crate::optim::{Adam, Optimizer, Sgd, StepLr, clip_grad_norm};
use crate::session::{Mode, Session};
use crate::store::ParamStore;

/// A model and its data, as seen by [`train`].
pub trait Task {
    /// Number of training examples; mini-batches are drawn from `0..num_train()`.
    fn num_train(&self) -> usize;

    /// The scalar training loss of the examples `batch` (a mini-batch of indices). The session
    /// has been begun in training mode with this batch's dropout seed.
    fn train_loss(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        batch: &[usize],
    ) -> Result<Var, NnError>;

    /// The validation loss of the current parameters (lower is better). Call
    /// `s.begin(Mode::Eval, 0)` before each chunk evaluated on the session.
    fn valid_loss(&self, s: &mut Session<f32>, p: &ParamStore<f32>) -> Result<f64, NnError>;

    /// Called after every epoch — after validation and model selection, before the
    /// checkpoint is written — with the epoch's summary and the current parameters. The
    /// default does nothing; override it to log, draw progress or compute extra validation
    /// metrics. It cannot change the training (it sees the parameters read-only), so
    /// training stays deterministic whatever it does.
    fn on_epoch_end(&self, end: &EpochEnd<'_>) {
        let _ = end;
    }
}

/// What [`Task::on_epoch_end`] is told after each epoch.
#[derive(Clone, Copy, Debug)]
pub struct EpochEnd<'a> {
    /// The epoch just finished (0-based, counting resumed epochs).
    pub epoch: usize,
    /// Maximum epochs of the training.
    pub epochs: usize,
    /// Mean training loss of the epoch: the mean of its batches' losses (each batch counts
    /// once, a short last batch as much as a full one).
    pub train_loss: f64,
    /// Validation loss after the epoch.
    pub valid_loss: f64,
    /// Whether this epoch's parameters are the best so far (they become the selected model).
    pub improved: bool,
    /// The epoch of the best parameters so far.
    pub best_epoch: Option<usize>,
    /// Whether early stopping ends the training after this epoch.
    pub stopping: bool,
    /// The parameters after this epoch.
    pub params: &'a ParamStore<f32>,
}

/// Which optimiser to build.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum OptimizerConfig {
    /// Adam with the given learning rate and L2 weight decay.
    Adam {
        /// Learning rate.
        lr: f64,
        /// Weight decay.
        weight_decay: f64,
    },
    /// SGD with the given learning rate.
    Sgd {
        /// Learning rate.
        lr: f64,
    },
}

impl OptimizerConfig {
    fn build(self) -> Optimizer {
        match self {
            OptimizerConfig::Adam { lr, weight_decay } => {
                Optimizer::Adam(Adam::new(lr).with_weight_decay(weight_decay))
            }
            OptimizerConfig::Sgd { lr } => Optimizer::Sgd(Sgd::new(lr)),
        }
    }

    fn lr(self) -> f64 {
        match self {
            OptimizerConfig::Adam { lr, .. } | OptimizerConfig::Sgd { lr } => lr,
        }
    }
}

/// Settings of [`train`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// Maximum number of epochs.
    pub epochs: usize,
    /// Mini-batch size (the last batch of an epoch may be smaller).
    pub batch_size: usize,
    /// Seed of shuffling and dropout.
    pub seed: u64,
    /// Stop after this many epochs without a validation improvement (`None`: never).
    pub patience: Option<usize>,
    /// The optimiser.
    pub optimizer: OptimizerConfig,
    /// Learning-rate schedule per epoch.
    pub step_lr: Option<StepLr>,
    /// Global gradient-norm clipping.
    pub clip_norm: Option<f64>,
    /// Checkpoint file written after every epoch; training resumes from it if it exists, with
    /// the same [`ResumeSettings`] (batch size, seed, optimiser, schedule, clipping, shards
    /// and number of training examples; others are [`NnError::ResumeMismatch`]). The epoch
    /// budget and the patience may change between runs (a training that stopped early stays
    /// stopped).
    pub checkpoint: Option<PathBuf>,
    /// Stop after this many epochs of *this call* (to interrupt deliberately; `None`: run to
    /// the end). Resuming later continues exactly where it stopped.
    pub max_epochs_this_run: Option<usize>,
    /// Show a progress bar on stderr (only drawn when stderr is a terminal).
    pub progress: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 10,
            batch_size: 32,
            seed: 0,
            patience: None,
            optimizer: OptimizerConfig::Adam {
                lr: 5e-4,
                weight_decay: 0.0,
            },
            step_lr: None,
            clip_norm: None,
            checkpoint: None,
            max_epochs_this_run: None,
            progress: false,
        }
    }
}

/// What [`train`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainReport {
    /// Mean training loss per epoch (all epochs, including resumed ones).
    pub train_losses: Vec<f64>,
    /// Validation loss per epoch.
    pub valid_losses: Vec<f64>,
    /// Epoch (0-based) whose parameters were selected.
    pub best_epoch: Option<usize>,
    /// Its validation loss.
    pub best_valid: f64,
    /// Epochs completed in all.
    pub epochs_done: usize,
    /// Whether early stopping ended training.
    pub stopped_early: bool,
    /// Whether training is complete (all epochs or early stop) rather than interrupted by
    /// `max_epochs_this_run`.
    pub finished: bool,
    /// Epochs that were already done in the checkpoint this call resumed from.
    pub resumed_from: Option<usize>,
    /// Wall-clock seconds of all completed epochs, summed over every run that trained them
    /// (a resumed training counts its earlier runs' epochs too; see [`TrainState::seconds`]).
    /// Not deterministic, unlike everything else here.
    ///
    /// [`TrainState::seconds`]: crate::checkpoint::TrainState::seconds
    #[serde(default)]
    pub seconds: f64,
}

impl TrainReport {
    /// The report without its wall time, for comparing two trainings' results.
    pub fn without_time(&self) -> Self {
        Self {
            seconds: 0.0,
            ..self.clone()
        }
    }
}

/// A 64-bit mix of the seed with a purpose and indices (SplitMix64 finaliser), so every
/// (epoch, batch) has an independent, reproducible stream.
pub fn mix_seed(seed: u64, parts: &[u64]) -> u64 {
    let mut z = seed ^ 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        z ^= p
            .wrapping_add(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(z << 6)
            .wrapping_add(z >> 2);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

/// The order of training examples in `epoch`: a Fisher–Yates shuffle seeded by
/// `(seed, epoch)`.
pub fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, &[1, epoch as u64]));
    let mut order: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = ((rng.next_u64() as u128 * (i as u128 + 1)) >> 64) as usize;
        order.swap(i, j);
    }
    order
}

fn validate(cfg: &TrainConfig, n: usize) -> Result<(), NnError> {
    if cfg.epochs == 0 {
        // nothing would be trained, and the untrained model would be written as the result
        return Err(NnError::Config {
            field: "epochs",
            value: "0".into(),
            expected: "at least 1 epoch",
        });
    }
    if cfg.batch_size == 0 {
        return Err(NnError::Config {
            field: "batch_size",
            value: "0".into(),
            expected: "at least 1",
        });
    }
    if n == 0 {
        return Err(NnError::Config {
            field: "num_train",
            value: "0".into(),
            expected: "at least one training example",
        });
    }
    if cfg.patience == Some(0) {
        return Err(NnError::Config {
            field: "patience",
            value: "0".into(),
            expected: "at least 1 epoch without improvement (or none, to never stop early)",
        });
    }
    let lr = cfg.optimizer.lr();
    if !(lr > 0.0 && lr.is_finite()) {
        return Err(NnError::Config {
            field: "optimizer.lr",
            value: lr.to_string(),
            expected: "a positive finite learning rate",
        });
    }
    if let OptimizerConfig::Adam { weight_decay, .. } = cfg.optimizer
        && !(weight_decay >= 0.0 && weight_decay.is_finite())
    {
        // a negative decay pushes every weight away from zero, growing without bound
        return Err(NnError::Config {
            field: "optimizer.weight_decay",
            value: weight_decay.to_string(),
            expected: "a finite weight decay >= 0",
        });
    }
    if let Some(c) = cfg.clip_norm
        && !(c > 0.0 && c.is_finite())
    {
        return Err(NnError::Config {
            field: "clip_norm",
            value: c.to_string(),
            expected: "a positive finite norm",
        });
    }
    if let Some(s) = cfg.step_lr {
        // A deserialised schedule has not been through `StepLr::new`'s checks.
        StepLr::new(s.step_size, s.gamma)?;
    }
    Ok(())
}

/// The value of a task's training loss, which must be a 1 × 1 value ([`NnError::Task`]
/// otherwise: a task that returned, say, a per-item loss row panicked in the tape).
fn scalar_loss(s: &Session<f32>, loss: smg_autodiff::Var) -> Result<f64, NnError> {
    let (r, c) = s.tape.shape(loss);
    if (r, c) != (1, 1) {
        return Err(NnError::Task(format!(
            "the training loss is a {r} x {c} value; expected a scalar (1 x 1): reduce it, e.g. \
             with a mean"
        )));
    }
    Ok(f64::from(s.tape.scalar(loss)))
}

/// Trains the parameters in `store` on `task`.
///
/// Each epoch visits the training examples in a seeded random order in mini-batches, then
/// evaluates the validation loss. The parameters with the best validation loss are kept and
/// written back into `store` at the end (best-model selection); training stops early after
/// `patience` epochs without improvement. With a checkpoint path, the full state (parameters,
/// running statistics, optimiser, history, best model) is written atomically after every epoch,
/// and an existing checkpoint is resumed: the result is bit-identical to an uninterrupted run.
/// `arch_hash` (see [`checkpoint::architecture_hash`]) guards against resuming another model,
/// and the checkpoint's [`ResumeSettings`] against resuming it with other training settings
/// ([`NnError::ResumeMismatch`], `store` untouched; a checkpoint of format 1 or 2 did not
/// record them and resumes unchecked). The data itself is not fingerprinted: resuming on
/// other examples of the same count is the caller's to prevent.
///
/// A NaN or infinite training loss stops training with [`NnError::NonFiniteLoss`], and a
/// finite loss with NaN or infinite gradients with [`NnError::NonFiniteGradient`]; either way
/// `store` is restored to its state at the start of that epoch and the checkpoint on disk (the
/// last good epoch) is left untouched.
pub fn train<M: Task>(
    task: &M,
    store: &mut ParamStore<f32>,
    cfg: &TrainConfig,
    arch_hash: u64,
) -> Result<TrainReport, NnError> {
    run(
        task,
        store,
        cfg,
        arch_hash,
        1,
        &mut Sequential(Session::new()),
    )
}

/// [`train`] with every mini-batch split into `shards` contiguous parts whose losses and
/// gradients are computed in parallel (rayon, one session per shard) and combined in shard
/// order, weighted by shard size — exact for losses that are means over the batch, except that
/// batch statistics (BatchNorm) are per shard, as with PyTorch's `DataParallel`; the running
/// statistics move by the shard-size-weighted mean of the shards' updates.
///
/// The result depends on `shards`, never on the number of threads: the same seed gives
/// bit-identical weights with 1 or 2 threads.
///
/// # Errors
/// As [`train`], and a configuration error for `shards = 0` or more shards than the batch size.
pub fn train_sharded<M: Task + Sync>(
    task: &M,
    store: &mut ParamStore<f32>,
    cfg: &TrainConfig,
    arch_hash: u64,
    shards: usize,
) -> Result<TrainReport, NnError> {
    if shards == 0 {
        return Err(NnError::Config {
            field: "shards",
            value: "0".into(),
            expected: "at least 1",
        });
    }
    if shards > cfg.batch_size.max(1) {
        // Each shard holds part of a batch; more shards than items would only allocate
        // sessions that never run (a shard count of 2^40 from a configuration aborted).
        return Err(NnError::Config {
            field: "shards",
            value: shards.to_string(),
            expected: "at most the batch size",
        });
    }
    if shards == 1 {
        return train(task, store, cfg, arch_hash);
    }
    let mut st = Sharded {
        sessions: (0..shards).map(|_| Session::new()).collect(),
        grads: (0..shards).map(|_| Gradients::new()).collect(),
    };
    run(task, store, cfg, arch_hash, shards, &mut st)
}

/// Computes one mini-batch's loss value and gradients (and applies running-statistics
/// updates to the store).
trait Stepper<M> {
    fn step(
        &mut self,
        task: &M,
        store: &mut ParamStore<f32>,
        batch: &[usize],
        seed: u64,
        grads: &mut Gradients<f32>,
    ) -> Result<f64, NnError>;
}

struct Sequential(Session<f32>);

impl<M: Task> Stepper<M> for Sequential {
    fn step(
        &mut self,
        task: &M,
        store: &mut ParamStore<f32>,
        batch: &[usize],
        seed: u64,
        grads: &mut Gradients<f32>,
    ) -> Result<f64, NnError> {
        let s = &mut self.0;
        s.begin(Mode::Train, seed);
        let loss = task.train_loss(s, store, batch)?;
        let value = scalar_loss(s, loss)?;
        if value.is_finite() {
            grads.zero();
            s.tape.backward(loss, grads);
            s.apply_updates(store);
        }
        Ok(value)
    }
}

struct Sharded {
    sessions: Vec<Session<f32>>,
    grads: Vec<Gradients<f32>>,
}

impl<M: Task + Sync> Stepper<M> for Sharded {
    fn step(
        &mut self,
        task: &M,
        store: &mut ParamStore<f32>,
        batch: &[usize],
        seed: u64,
        grads: &mut Gradients<f32>,
    ) -> Result<f64, NnError> {
        use rayon::prelude::*;
        let chunk = batch.len().div_ceil(self.sessions.len()).max(1);
        let parts: Vec<&[usize]> = batch.chunks(chunk).collect();
        let k = parts.len();
        let p: &ParamStore<f32> = store;
        let results: Vec<Result<f64, NnError>> = self.sessions[..k]
            .par_iter_mut()
            .zip(self.grads[..k].par_iter_mut())
            .zip(parts.par_iter())
            .enumerate()
            .map(|(i, ((s, g), part))| {
                s.begin(Mode::Train, mix_seed(seed, &[3, i as u64]));
                let loss = task.train_loss(s, p, part)?;
                let v = scalar_loss(s, loss)?;
                g.zero();
                if v.is_finite() {
                    s.tape.backward(loss, g);
                }
                Ok(v)
            })
            .collect();
        let mut value = 0.0;
        grads.zero();
        let total = batch.len() as f64;
        for (i, r) in results.into_iter().enumerate() {
            let w = parts[i].len() as f64 / total;
            value += w * r?;
            self.grads[i].scale(w as f32);
            for (id, m) in self.grads[i].iter() {
                grads.accumulate(id, m);
            }
        }
        if !value.is_finite() {
            return Ok(value);
        }
        // Running statistics: the shard-size-weighted mean of the shards' new values.
        let updates: Vec<Vec<(smg_autodiff::ParamId, faer::Mat<f32>)>> = self.sessions[..k]
            .iter_mut()
            .map(Session::take_updates)
            .collect();
        if let Some(first) = updates.first() {
            // By position, so every shard must have queued the same updates (the layers queue
            // unchanged statistics when a shard has none): a mismatch is refused rather than
            // mixing one layer's statistics into another's.
            for (i, ups) in updates.iter().enumerate() {
                let same = ups.len() == first.len()
                    && ups.iter().zip(first).all(|((a, _), (b, _))| a == b);
                if !same {
                    return Err(NnError::Task(format!(
                        "batch shard {i} queued {} running-statistics updates, shard 0 {} (or \
                         for other parameters): every shard's forward pass must queue the same \
                         updates",
                        ups.len(),
                        first.len()
                    )));
                }
            }
            for (u, (id, m0)) in first.iter().enumerate() {
                let mut acc = faer::Mat::<f32>::zeros(m0.nrows(), m0.ncols());
                for (i, ups) in updates.iter().enumerate() {
                    let w = (parts[i].len() as f64 / total) as f32;
                    if let Some((_, m)) = ups.get(u) {
                        for j in 0..m.ncols() {
                            for (a, &x) in acc.col_as_slice_mut(j).iter_mut().zip(m.col_as_slice(j))
                            {
                                *a += w * x;
                            }
                        }
                    }
                }
                *store.value_mut(*id) = acc;
            }
        }
        Ok(value)
    }
}

fn run<M: Task, S: Stepper<M>>(
    task: &M,
    store: &mut ParamStore<f32>,
    cfg: &TrainConfig,
    arch_hash: u64,
    shards: usize,
    stepper: &mut S,
) -> Result<TrainReport, NnError> {
    let n = task.num_train();
    validate(cfg, n)?;
    let settings = ResumeSettings::of(cfg, shards, n);
    let base_lr = cfg.optimizer.lr();
    let mut opt = cfg.optimizer.build();
    let mut state = TrainState {
        epochs_done: 0,
        train_losses: Vec::new(),
        valid_losses: Vec::new(),
        best_valid: f64::INFINITY,
        best_epoch: None,
        bad_epochs: 0,
        stopped: false,
        best: checkpoint::snapshot(store),
        seconds: 0.0,
        settings: Some(settings.clone()),
    };
    let mut resumed_from = None;
    if let Some(path) = &cfg.checkpoint
        && path.exists()
    {
        let ck = Checkpoint::load(path, arch_hash)?;
        // Before anything is restored into `store`.
        if let Some(was) = ck.train.as_ref().and_then(|t| t.settings.as_ref())
            && let Some((field, checkpoint, now)) = was.first_difference(&settings)
        {
            return Err(NnError::ResumeMismatch {
                path: path.clone(),
                field,
                checkpoint,
                now,
            });
        }
        // The best model's tensors are restored when training ends; check now that they fit,
        // rather than after the remaining epochs — and before `store` is changed, so that a
        // refused checkpoint leaves it as it was.
        if let Some(t) = &ck.train {
            checkpoint::restore(&mut store.clone(), &t.best, path)?;
        }
        checkpoint::restore(store, &ck.tensors, path)?;
        if let Some(o) = ck.optimizer {
            opt = o;
        }
        match ck.train {
            // Parameters alone (`Checkpoint::of_store`): the best so far are the loaded ones.
            None => state.best = checkpoint::snapshot(store),
            Some(t) => {
                resumed_from = Some(t.epochs_done);
                // A checkpoint of format 1 or 2 did not record its settings: from now on the
                // current ones are.
                state = TrainState {
                    settings: Some(settings),
                    ..t
                };
            }
        }
    }

    let batches_per_epoch = n.div_ceil(cfg.batch_size);
    let remaining = cfg.epochs.saturating_sub(state.epochs_done);
    let bar = if cfg.progress && std::io::stderr().is_terminal() && !state.stopped {
        ProgressBar::with_draw_target(
            Some(remaining.saturating_mul(batches_per_epoch) as u64),
            ProgressDrawTarget::stderr(),
        )
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) = ProgressStyle::with_template(
        "{bar:30} {pos}/{len} batches  epoch {msg}  [{elapsed_precise}<{eta_precise}]",
    ) {
        bar.set_style(style);
    }

    let mut session = Session::<f32>::new();
    let mut grads = Gradients::new();
    let mut epoch_start = store.clone();
    let mut run_epochs = 0;
    while state.epochs_done < cfg.epochs && !state.stopped {
        if cfg.max_epochs_this_run.is_some_and(|m| run_epochs >= m) {
            break;
        }
        let epoch = state.epochs_done;
        if let Some(s) = cfg.step_lr {
            opt.set_lr(s.lr_at(base_lr, epoch));
        }
        let clock = std::time::Instant::now();
        crate::optim::copy_store(&mut epoch_start, store);
        let order = epoch_order(n, cfg.seed, epoch);
        let mut total = 0.0f64;
        for (b, batch) in order.chunks(cfg.batch_size).enumerate() {
            let seed = mix_seed(cfg.seed, &[2, epoch as u64, b as u64]);
            let value = stepper.step(task, store, batch, seed, &mut grads)?;
            if !value.is_finite() {
                crate::optim::copy_store(store, &epoch_start);
                return Err(NnError::NonFiniteLoss {
                    epoch,
                    batch: b,
                    value,
                    last_good_epoch: epoch.checked_sub(1),
                });
            }
            total += value;
            // A finite loss can still have NaN or infinite gradients (a square root at 0, an
            // f32 overflow in a long roll-out): stepping them would write NaN into every
            // parameter and then into the epoch's checkpoint, which no resume gets past.
            let norm = grads.global_norm();
            if !norm.is_finite() {
                crate::optim::copy_store(store, &epoch_start);
                return Err(NnError::NonFiniteGradient {
                    epoch,
                    batch: b,
                    norm,
                    last_good_epoch: epoch.checked_sub(1),
                });
            }
            if let Some(c) = cfg.clip_norm {
                clip_grad_norm(&mut grads, c)?;
            }
            opt.step(store, &grads)?;
            bar.inc(1);
        }
        let train_loss = total / batches_per_epoch as f64;
        let valid = task.valid_loss(&mut session, store)?;
        state.train_losses.push(train_loss);
        state.valid_losses.push(valid);
        let improved = valid < state.best_valid;
        if improved {
            state.best_valid = valid;
            state.best_epoch = Some(epoch);
            state.bad_epochs = 0;
            state.best = checkpoint::snapshot(store);
        } else {
            state.bad_epochs += 1;
            if cfg.patience.is_some_and(|p| state.bad_epochs >= p) {
                state.stopped = true;
            }
        }
        state.epochs_done += 1;
        state.seconds += clock.elapsed().as_secs_f64();
        run_epochs += 1;
        task.on_epoch_end(&EpochEnd {
            epoch,
            epochs: cfg.epochs,
            train_loss,
            valid_loss: valid,
            improved,
            best_epoch: state.best_epoch,
            stopping: state.stopped,
            params: store,
        });
        bar.set_message(format!(
            "{}  train {train_loss:.4e}  valid {valid:.4e}",
            epoch + 1
        ));
        if let Some(path) = &cfg.checkpoint {
            let ck = Checkpoint {
                epoch: state.epochs_done,
                tensors: checkpoint::snapshot(store),
                optimizer: Some(opt.clone()),
                train: Some(state.clone()),
            };
            ck.save(path, arch_hash)?;
        }
    }
    bar.finish_and_clear();
    let finished = state.stopped || state.epochs_done >= cfg.epochs;
    if finished && state.best_epoch.is_some() {
        let path = cfg.checkpoint.clone().unwrap_or_default();
        checkpoint::restore(store, &state.best, &path)?;
    }
    Ok(TrainReport {
        train_losses: state.train_losses,
        valid_losses: state.valid_losses,
        best_epoch: state.best_epoch,
        best_valid: state.best_valid,
        epochs_done: state.epochs_done,
        stopped_early: state.stopped,
        finished,
        resumed_from,
        seconds: state.seconds,
    })
}
