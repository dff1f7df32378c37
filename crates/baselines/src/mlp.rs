//! MLP: a fully connected ReLU network over the flat input (thesis §5.2.2: two hidden layers
//! of 256), trained through the multi-step roll-out.

use std::path::Path;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use smg_data::{Dataset, ForecastInput, ForwardModel, ModelError, StateTensor, Units};
use smg_nn::{Activation, Mlp, ParamStore, architecture_hash, mix_seed};

use crate::common::{
    FitOptions, FitReport, ModelDims, TrainSettings, Trained, check_common, check_sets, config,
    load_meta, load_weights, predict_chunked, save_model, train_rollout,
};
use crate::error::Result;
use crate::flat::{FlatInput, FlatNet};

/// Configuration of the MLP baseline (defaults: the thesis' 204 → 256 → 256 → 36 for the soft
/// hand, PyTorch initialisation, trained through 10-step roll-outs with the Gaussian NLL).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MlpConfig {
    /// Input and output definition.
    pub input: FlatInput,
    /// Hidden layer widths (ReLU after each), at most [`MAX_MLP_LAYERS`] of them.
    pub hidden: Vec<usize>,
    /// Training.
    pub train: TrainSettings,
}

impl Default for MlpConfig {
    fn default() -> Self {
        Self {
            input: FlatInput::default(),
            hidden: vec![256, 256],
            train: TrainSettings::default(),
        }
    }
}

impl MlpConfig {
    fn validate(&self) -> Result<()> {
        self.input.validate()?;
        if self.hidden.len() > MAX_MLP_LAYERS {
            return Err(config(
                "mlp.hidden",
                format!("{} hidden layers", self.hidden.len()),
                "at most 64 hidden layers (MAX_MLP_LAYERS; the thesis uses 2)",
            ));
        }
        if self.hidden.contains(&0) || self.hidden.iter().any(|&h| h > smg_nn::MAX_DIM) {
            return Err(config(
                "mlp.hidden",
                format!("{:?}", self.hidden),
                "widths from 1 to 2^20 (smg_nn::MAX_DIM)",
            ));
        }
        self.train.validate("mlp.train")
    }
}

/// Most hidden layers an [`MlpConfig`] may ask for (the thesis uses 2).
pub const MAX_MLP_LAYERS: usize = 64;

/// The MLP baseline (a [`ForwardModel`] named `mlp`).
#[derive(Clone, Debug)]
pub struct MlpModel {
    config: MlpConfig,
    dims: ModelDims,
    units: Units,
    net: FlatNet,
    store: ParamStore<f32>,
}

const KIND: &str = "mlp";
const CHUNK: usize = 512;

impl MlpModel {
    /// An untrained model for data of `dims` in `units`, initialised from
    /// `config.train.seed`.
    pub fn new(config: &MlpConfig, dims: ModelDims, units: Units) -> Result<Self> {
        config.validate()?;
        dims.validate()?;
        let mut store = ParamStore::new();
        let mut rng = ChaCha8Rng::seed_from_u64(mix_seed(config.train.seed, &[0x22]));
        let mut sizes = vec![config.input.in_features(dims)];
        sizes.extend_from_slice(&config.hidden);
        sizes.push(config.input.out_features(dims));
        let mlp = Mlp::new(&mut store, "mlp", &sizes, Activation::Relu, false, &mut rng)?;
        Ok(Self {
            config: config.clone(),
            dims,
            units,
            net: FlatNet {
                name: "mlp",
                input: config.input,
                dims,
                mlp,
            },
            store,
        })
    }

    /// Trains an MLP on `train` through the multi-step roll-out, selecting the epoch with the
    /// lowest validation roll-out MSE on `valid` (smg-nn's loop: checkpoints, resume, early
    /// stopping). Absent nodes are zero in the input and excluded from the loss. The best
    /// epoch is restored once the training has finished (`report.train.finished`); a run
    /// stopped by `FitOptions::max_epochs_this_run` returns its last epoch's parameters.
    pub fn fit(
        train: &Dataset,
        valid: &Dataset,
        config: &MlpConfig,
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
            false,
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
    pub fn config(&self) -> &MlpConfig {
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
        architecture_hash(
            &format!(
                "{KIND}|{:?}|{:?}|{:?}",
                self.config.input, self.config.hidden, self.dims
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

    /// Loads a model saved by [`MlpModel::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let (config, dims, units): (MlpConfig, _, _) = load_meta(dir, KIND)?;
        let mut m = Self::new(&config, dims, units)?;
        let hash = m.arch_hash();
        load_weights(dir, &mut m.store, hash)?;
        Ok(m)
    }
}

impl ForwardModel for MlpModel {
    fn name(&self) -> &str {
        "mlp"
    }
    fn num_params(&self) -> usize {
        self.store.num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        check_common("mlp", self.dims, self.units, input)?;
        self.net.check_input(input)?;
        predict_chunked(&self.net, &self.store, input, CHUNK)
    }
}
