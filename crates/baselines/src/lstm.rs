//! LSTM: NRI's recurrent baseline adapted to actions (thesis §5.2.3). Per node, with
//! parameters shared by all nodes ("single", the default): a 2-layer ReLU MLP in, a 2-layer
//! LSTM over time, a 2-layer MLP out, and a residual prediction of the state; the frame's
//! action is appended to every node's input. A burn-in over ground-truth context frames
//! initialises the recurrent state, then the model rolls out on its own predictions. The
//! "joint" variant concatenates all nodes' embeddings into one LSTM, as NRI's
//! `RecurrentBaseline` (and the original SMG code) does.

use std::path::Path;
use std::time::Instant;

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use smg_autodiff::Var;
use smg_data::{Dataset, ForecastInput, ForwardModel, ModelError, StateTensor, Units};
use smg_nn::{
    Dropout, Init, Linear, Lstm, LstmState, Mode, ParamStore, Session, architecture_hash, mix_seed,
};

use crate::common::{
    FitOptions, FitReport, Layout, ModelDims, Rollout, RolloutNet, TrainSettings, Trained, Windows,
    check_common, check_sets, config, load_meta, load_weights, predict_chunked, save_model,
    train_rollout,
};
use crate::error::Result;

/// Which recurrent baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum LstmVariant {
    /// One LSTM per node with shared parameters (thesis §5.2.3, NRI's "LSTM (single)"); works
    /// for any number of nodes.
    #[default]
    Single,
    /// All nodes' embeddings concatenated into one LSTM (NRI's "LSTM (joint)"); built for a
    /// fixed N.
    Joint,
}

/// Most stacked layers an [`LstmConfig`] may ask for (the thesis uses 2).
pub const MAX_LSTM_LAYERS: usize = 64;

/// Configuration of the LSTM baseline (defaults: the thesis' — widths 256, 2 LSTM layers,
/// 50 burn-in frames, 10 predicted steps, Gaussian NLL; NRI's Xavier-normal initialisation
/// with bias 0.1 for the MLPs, PyTorch's for the LSTM).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LstmConfig {
    /// Single (per node) or joint.
    pub variant: LstmVariant,
    /// Width of the input and output MLPs, and of the single LSTM.
    pub hidden: usize,
    /// Stacked LSTM layers, 1 to [`MAX_LSTM_LAYERS`].
    pub layers: usize,
    /// Width of the joint LSTM and output MLP (`None`: N × `hidden`, as NRI).
    pub joint_hidden: Option<usize>,
    /// Dropout after the first input layer (NRI's `do_prob`, 0 by default).
    pub dropout: f64,
    /// At most this many trailing context frames are fed as ground truth to initialise the
    /// state (training windows have exactly this context).
    pub burn_in: usize,
    /// Also train on the burn-in's one-step predictions of the context frames (as NRI).
    pub burn_in_loss: bool,
    /// Training (default windows: stride 10).
    pub train: TrainSettings,
}

impl Default for LstmConfig {
    fn default() -> Self {
        Self {
            variant: LstmVariant::Single,
            hidden: 256,
            layers: 2,
            joint_hidden: None,
            dropout: 0.0,
            burn_in: 50,
            burn_in_loss: true,
            train: TrainSettings {
                windows: Windows {
                    horizon: 10,
                    stride: 10,
                    first_start: 0,
                    max_per_sample: None,
                    first_prediction: None,
                },
                ..TrainSettings::default()
            },
        }
    }
}

impl LstmConfig {
    fn validate(&self) -> Result<()> {
        if self.hidden == 0 {
            return Err(config("lstm.hidden", 0, "at least 1"));
        }
        if self.layers == 0 {
            return Err(config("lstm.layers", 0, "at least 1"));
        }
        if self.layers > MAX_LSTM_LAYERS {
            // (a mistyped 10^6 layers of width 1 built and then took minutes per step)
            return Err(config(
                "lstm.layers",
                self.layers,
                "at most 64 stacked layers (MAX_LSTM_LAYERS; the thesis uses 2)",
            ));
        }
        if self.joint_hidden == Some(0) {
            return Err(config("lstm.joint_hidden", 0, "at least 1"));
        }
        if self.burn_in == 0 {
            return Err(config("lstm.burn_in", 0, "at least 1"));
        }
        crate::common::check_sizes(&[
            ("lstm.hidden", self.hidden),
            ("lstm.layers", self.layers),
            ("lstm.joint_hidden", self.joint_hidden.unwrap_or(1)),
            ("lstm.burn_in", self.burn_in),
        ])?;
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(config(
                "lstm.dropout",
                self.dropout,
                "a probability in [0, 1)",
            ));
        }
        self.train.validate("lstm.train")
    }
}

#[derive(Clone, Debug)]
struct LstmNet {
    variant: LstmVariant,
    dims: ModelDims,
    burn_in: usize,
    fc1: Linear,
    fc2: Linear,
    dropout: Dropout,
    rnn: Lstm,
    out1: Linear,
    out2: Linear,
}

impl LstmNet {
    fn new(
        store: &mut ParamStore<f32>,
        cfg: &LstmConfig,
        dims: ModelDims,
        seed: u64,
    ) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(seed, &[0x33]));
        let init = Init::XavierNormal { bias: 0.1 };
        let h = cfg.hidden;
        let n_in = dims.state_dims + dims.action_dims;
        let fc1 = Linear::new(store, "lstm.fc1", n_in, h, true, init, &mut rng)?;
        let fc2 = Linear::new(store, "lstm.fc2", h, h, true, init, &mut rng)?;
        let (rnn_in, j, out) = match cfg.variant {
            LstmVariant::Single => (h, h, dims.state_dims),
            LstmVariant::Joint => (
                dims.nodes * h,
                cfg.joint_hidden.unwrap_or(dims.nodes * h),
                dims.nodes * dims.state_dims,
            ),
        };
        let rnn = Lstm::new(store, "lstm.rnn", rnn_in, j, cfg.layers, &mut rng)?;
        let out1 = Linear::new(store, "lstm.out1", j, j, true, init, &mut rng)?;
        let out2 = Linear::new(store, "lstm.out2", j, out, true, init, &mut rng)?;
        Ok(Self {
            variant: cfg.variant,
            dims,
            burn_in: cfg.burn_in,
            fc1,
            fc2,
            dropout: Dropout::new(cfg.dropout)?,
            rnn,
            out1,
            out2,
        })
    }

    /// The per-node input MLP on `state` (`Ds × items`) and `act` (`F × items`).
    fn embed(&self, s: &mut Session<f32>, p: &ParamStore<f32>, state: Var, act: Var) -> Var {
        let x = if self.dims.action_dims > 0 {
            s.tape.concat_rows(&[state, act])
        } else {
            state
        };
        let h = self.fc1.forward(s, p, x);
        let h = s.tape.relu(h);
        let h = self.dropout.forward(s, h);
        let h = self.fc2.forward(s, p, h);
        s.tape.relu(h)
    }

    /// One step: `x` is the frame in the net's layout, `act` the action `F × B`; returns the
    /// predicted next frame (absent nodes zero).
    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        x: Var,
        act: &Mat<f32>,
        mask: &[bool],
        nodes: usize,
        state: &mut LstmState,
    ) -> Var {
        let b = act.ncols();
        let (f, ds) = (self.dims.action_dims, self.dims.state_dims);
        match self.variant {
            LstmVariant::Single => {
                // Columns b·N + n.
                let a = s.tape.constant_fn(f, b * nodes, |i, j| act[(i, j / nodes)]);
                let h = self.embed(s, p, x, a);
                let h = self.rnn.step(s, p, h, state);
                let h = self.out1.forward(s, p, h);
                let h = s.tape.relu(h);
                let d = self.out2.forward(s, p, h);
                let y = s.tape.add(x, d);
                let m = Layout::Nodes.mask(b, nodes, ds, mask);
                s.tape.mul_mask(y, &m)
            }
            LstmVariant::Joint => {
                // Per-node columns n·B + b.
                let parts: Vec<Var> = (0..nodes)
                    .map(|n| s.tape.slice_rows(x, n * ds, ds))
                    .collect();
                let xn = s.tape.concat_cols(&parts);
                let a = s.tape.constant_fn(f, b * nodes, |i, j| act[(i, j % b)]);
                let h = self.embed(s, p, xn, a);
                let hd = s.tape.shape(h).0;
                let hm = Mat::from_fn(hd, b * nodes, |_, j| {
                    if mask[(j % b) * nodes + j / b] {
                        1.0
                    } else {
                        0.0
                    }
                });
                let h = s.tape.mul_mask(h, &hm);
                let per: Vec<Var> = (0..nodes).map(|n| s.tape.slice_cols(h, n * b, b)).collect();
                let hj = s.tape.concat_rows(&per);
                let h = self.rnn.step(s, p, hj, state);
                let h = self.out1.forward(s, p, h);
                let h = s.tape.relu(h);
                let d = self.out2.forward(s, p, h);
                let y = s.tape.add(x, d);
                let m = Layout::Flat.mask(b, nodes, ds, mask);
                s.tape.mul_mask(y, &m)
            }
        }
    }

    /// The burn-in and roll-out. With `truncate` (evaluation only) the tape is restarted after
    /// every step, carrying the state over as constants, and the predictions are returned as
    /// values; otherwise everything stays on the tape for backpropagation.
    fn run(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        input: &ForecastInput,
        truncate: bool,
    ) -> (Rollout, Vec<Mat<f32>>) {
        let layout = self.layout();
        let c = input.context_len();
        let (b, n) = (input.batch(), input.nodes());
        let k = self.burn_in.min(c);
        let items = match self.variant {
            LstmVariant::Single => b * n,
            LstmVariant::Joint => b,
        };
        let mut state = self.rnn.zero_state(s, items);
        let mut roll = Rollout {
            steps: Vec::with_capacity(input.horizon()),
            burn_in: Vec::with_capacity(k.saturating_sub(1)),
        };
        let mut values = Vec::new();
        let mut prev: Option<Var> = None;
        let total = k - 1 + input.horizon();
        for step in 0..total {
            // Frame fed at this step: context frame c−k+step during the burn-in.
            let frame = c - k + step;
            let x = match prev {
                Some(y) if frame >= c => y,
                _ => {
                    let m = layout.frame(&input.context.state, frame, &input.mask);
                    s.tape.constant(m)
                }
            };
            let act = crate::common::action_at(input, frame);
            let mut y = self.step(s, p, x, &act, &input.mask, n, &mut state);
            if truncate {
                let yv = s.tape.value(y).clone();
                let hv: Vec<Mat<f32>> = state.h.iter().map(|&v| s.tape.value(v).clone()).collect();
                let cv: Vec<Mat<f32>> = state.c.iter().map(|&v| s.tape.value(v).clone()).collect();
                s.begin(Mode::Eval, 0);
                state = LstmState {
                    h: hv.into_iter().map(|m| s.tape.constant(m)).collect(),
                    c: cv.into_iter().map(|m| s.tape.constant(m)).collect(),
                };
                if frame + 1 >= c {
                    values.push(yv.clone());
                }
                y = s.tape.constant(yv);
            } else if frame + 1 >= c {
                roll.steps.push(y);
            } else {
                roll.burn_in.push((frame + 1, y));
            }
            prev = Some(y);
        }
        (roll, values)
    }

    fn check_input(&self, input: &ForecastInput) -> Result<(), ModelError> {
        if self.variant == LstmVariant::Joint && input.nodes() != self.dims.nodes {
            return Err(ModelError::Unsupported {
                model: "lstm".into(),
                reason: format!(
                    "nodes: the joint LSTM is built for N = {}, input has {} (pad with absent nodes)",
                    self.dims.nodes,
                    input.nodes()
                ),
            });
        }
        Ok(())
    }
}

impl RolloutNet for LstmNet {
    fn name(&self) -> &str {
        "lstm"
    }
    fn layout(&self) -> Layout {
        match self.variant {
            LstmVariant::Single => Layout::Nodes,
            LstmVariant::Joint => Layout::Flat,
        }
    }
    fn train_context(&self) -> usize {
        self.burn_in
    }
    fn rollout(&self, s: &mut Session<f32>, p: &ParamStore<f32>, input: &ForecastInput) -> Rollout {
        self.run(s, p, input, false).0
    }
    fn predict_values(
        &self,
        s: &mut Session<f32>,
        p: &ParamStore<f32>,
        input: &ForecastInput,
    ) -> Vec<Mat<f32>> {
        if s.tape.is_recording() {
            let r = self.run(s, p, input, false).0;
            r.steps.iter().map(|&v| s.tape.value(v).clone()).collect()
        } else {
            self.run(s, p, input, true).1
        }
    }
}

/// The LSTM baseline (a [`ForwardModel`] named `lstm`).
#[derive(Clone, Debug)]
pub struct LstmModel {
    config: LstmConfig,
    dims: ModelDims,
    units: Units,
    net: LstmNet,
    store: ParamStore<f32>,
}

const KIND: &str = "lstm";
/// Batch items per evaluation chunk.
const CHUNK: usize = 64;

impl LstmModel {
    /// An untrained model for data of `dims` in `units`, initialised from
    /// `config.train.seed`.
    pub fn new(config: &LstmConfig, dims: ModelDims, units: Units) -> Result<Self> {
        config.validate()?;
        dims.validate()?;
        let mut store = ParamStore::new();
        let net = LstmNet::new(&mut store, config, dims, config.train.seed)?;
        Ok(Self {
            config: config.clone(),
            dims,
            units,
            net,
            store,
        })
    }

    /// Trains the LSTM on `train` (windows of `burn_in` context frames and the configured
    /// horizon) through burn-in and roll-out, selecting the epoch with the lowest validation
    /// roll-out MSE on `valid`. Absent nodes are zero in the input and excluded from the loss.
    /// The best epoch is restored once the training has finished (`report.train.finished`);
    /// a run stopped by `FitOptions::max_epochs_this_run` returns its last epoch's parameters.
    pub fn fit(
        train: &Dataset,
        valid: &Dataset,
        config: &LstmConfig,
        opts: &FitOptions,
    ) -> Result<Trained<Self>> {
        let start = Instant::now();
        let dims = check_sets(train, valid)?;
        let mut model = Self::new(config, dims, train.units())?;
        let hash = model.arch_hash();
        let (report, tw, vw) = train_rollout(
            &model.net,
            &mut model.store,
            train,
            valid,
            &config.train,
            config.burn_in_loss,
            opts,
            hash,
            CHUNK,
        )?;
        let report = FitReport {
            ridge: None,
            train: Some(report),
            refinement_kept: None,
            train_windows: tw,
            valid_windows: vw,
            num_params: model.num_params(),
            seconds: start.elapsed().as_secs_f64(),
        };
        Ok(Trained { model, report })
    }

    /// The configuration.
    pub fn config(&self) -> &LstmConfig {
        &self.config
    }
    /// The data dimensions it was built for.
    pub fn dims(&self) -> ModelDims {
        self.dims
    }
    /// The parameters.
    pub fn store(&self) -> &ParamStore<f32> {
        &self.store
    }

    fn arch_hash(&self) -> u64 {
        let c = &self.config;
        architecture_hash(
            &format!(
                "{KIND}|{:?}|{}|{}|{:?}|{}|{:?}",
                c.variant, c.hidden, c.layers, c.joint_hidden, c.burn_in, self.dims
            ),
            &self.store,
        )
    }

    /// Saves to `dir` (`model.json` + `weights.ckpt`).
    pub fn save(&self, dir: &Path) -> Result<()> {
        save_model(
            dir,
            KIND,
            &self.config,
            self.dims,
            self.units,
            &self.store,
            self.arch_hash(),
        )
    }

    /// Loads a model saved by [`LstmModel::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let (config, dims, units): (LstmConfig, _, _) = load_meta(dir, KIND)?;
        let mut m = Self::new(&config, dims, units)?;
        let hash = m.arch_hash();
        load_weights(dir, &mut m.store, hash)?;
        Ok(m)
    }
}

impl ForwardModel for LstmModel {
    fn name(&self) -> &str {
        "lstm"
    }
    fn num_params(&self) -> usize {
        self.store.num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        check_common("lstm", self.dims, self.units, input)?;
        self.net.check_input(input)?;
        predict_chunked(&self.net, &self.store, input, CHUNK)
    }
}
