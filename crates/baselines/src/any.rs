//! One entry point for all three baselines (what an experiment runner holds).

use std::path::Path;

use serde::{Deserialize, Serialize};
use smg_data::{Dataset, ForecastInput, ForwardModel, ModelError, StateTensor};

use crate::common::{FitOptions, Trained, saved_kind};
use crate::error::{BaselineError, Result};
use crate::linear::{LinearConfig, LinearModel};
use crate::lstm::{LstmConfig, LstmModel};
use crate::mlp::{MlpConfig, MlpModel};

/// The configuration of any baseline, tagged by `kind` in JSON
/// (`{"kind": "mlp", "hidden": [256, 256], …}`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum BaselineConfig {
    /// LINEAR.
    Linear(LinearConfig),
    /// MLP.
    Mlp(MlpConfig),
    /// LSTM.
    Lstm(LstmConfig),
}

impl BaselineConfig {
    /// `linear`, `mlp` or `lstm`.
    pub fn kind(&self) -> &'static str {
        match self {
            BaselineConfig::Linear(_) => "linear",
            BaselineConfig::Mlp(_) => "mlp",
            BaselineConfig::Lstm(_) => "lstm",
        }
    }
}

/// Any fitted baseline.
#[derive(Clone, Debug)]
pub enum Baseline {
    /// LINEAR.
    Linear(LinearModel),
    /// MLP.
    Mlp(MlpModel),
    /// LSTM.
    Lstm(LstmModel),
}

impl Baseline {
    /// Fits the configured baseline (see [`LinearModel::fit`], [`MlpModel::fit`],
    /// [`LstmModel::fit`]).
    pub fn fit(
        train: &Dataset,
        valid: &Dataset,
        config: &BaselineConfig,
        opts: &FitOptions,
    ) -> Result<Trained<Baseline>> {
        Ok(match config {
            BaselineConfig::Linear(c) => {
                let t = LinearModel::fit(train, valid, c, opts)?;
                Trained {
                    model: Baseline::Linear(t.model),
                    report: t.report,
                }
            }
            BaselineConfig::Mlp(c) => {
                let t = MlpModel::fit(train, valid, c, opts)?;
                Trained {
                    model: Baseline::Mlp(t.model),
                    report: t.report,
                }
            }
            BaselineConfig::Lstm(c) => {
                let t = LstmModel::fit(train, valid, c, opts)?;
                Trained {
                    model: Baseline::Lstm(t.model),
                    report: t.report,
                }
            }
        })
    }

    /// Its configuration.
    pub fn config(&self) -> BaselineConfig {
        match self {
            Baseline::Linear(m) => BaselineConfig::Linear(m.config().clone()),
            Baseline::Mlp(m) => BaselineConfig::Mlp(m.config().clone()),
            Baseline::Lstm(m) => BaselineConfig::Lstm(m.config().clone()),
        }
    }

    /// Saves to `dir` (`model.json` + `weights.ckpt`).
    pub fn save(&self, dir: &Path) -> Result<()> {
        match self {
            Baseline::Linear(m) => m.save(dir),
            Baseline::Mlp(m) => m.save(dir),
            Baseline::Lstm(m) => m.save(dir),
        }
    }

    /// Loads whichever baseline `dir` holds.
    pub fn load(dir: &Path) -> Result<Self> {
        match saved_kind(dir)?.as_str() {
            "linear" => Ok(Baseline::Linear(LinearModel::load(dir)?)),
            "mlp" => Ok(Baseline::Mlp(MlpModel::load(dir)?)),
            "lstm" => Ok(Baseline::Lstm(LstmModel::load(dir)?)),
            other => Err(BaselineError::WrongKind {
                path: dir.join(crate::common::MODEL_FILE),
                expected: "linear, mlp or lstm".into(),
                found: other.to_string(),
            }),
        }
    }

    fn inner(&self) -> &dyn ForwardModel {
        match self {
            Baseline::Linear(m) => m,
            Baseline::Mlp(m) => m,
            Baseline::Lstm(m) => m,
        }
    }
}

impl ForwardModel for Baseline {
    fn name(&self) -> &str {
        self.inner().name()
    }
    fn num_params(&self) -> usize {
        self.inner().num_params()
    }
    fn predict(&self, input: &ForecastInput) -> Result<StateTensor, ModelError> {
        self.inner().predict(input)
    }
}
