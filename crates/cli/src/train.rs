//! `smg train`: train one model on a data set file.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use smg_data::Dataset;
use smg_experiments::profile::FamilySettings;
use smg_experiments::registry::{ModelKind, ModelSpec};
use smg_experiments::standalone::{self, TrainOptions};

/// A model family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    /// LINEAR: ridge least squares on the last 5 frames and 6 actions.
    Linear,
    /// MLP baseline (two ReLU layers).
    Mlp,
    /// LSTM baseline (per node, shared parameters, 50-frame burn-in).
    Lstm,
    /// NRI with the Markovian MLP decoder.
    NriMlp,
    /// NRI with the GRU decoder (the SMG model).
    NriRnn,
    /// Repeat the last observed frame (no training; a reference).
    HoldLast,
}

impl ModelArg {
    /// The registry kind.
    pub fn kind(self) -> ModelKind {
        match self {
            ModelArg::Linear => ModelKind::Linear,
            ModelArg::Mlp => ModelKind::Mlp,
            ModelArg::Lstm => ModelKind::Lstm,
            ModelArg::NriMlp => ModelKind::NriMlp,
            ModelArg::NriRnn => ModelKind::NriRnn,
            ModelArg::HoldLast => ModelKind::HoldLast,
        }
    }
}

/// Train a forward model on a data set file and write it to a directory.
///
/// The files are `.smg` data sets (written by `smg simulate`, `smg data springs`, or imported
/// from NumPy with `smg data import-npy`), in original or normalised units: the normalisation
/// is fitted on the training file (unless it carries one) and stored with the model. Defaults
/// are the thesis' settings. Training checkpoints every epoch into DIR/model/train.ckpt; rerun
/// the same command to resume an interrupted training.
///
/// Example: smg train --model nri-rnn --train data/trainset.smg --valid data/testset0.smg
/// --epochs 50 --out runs/nri-rnn
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Model family.
    #[arg(long, value_enum)]
    pub model: ModelArg,
    /// NRI: decode on the ground-truth graph and train the encoder on it (needs edges).
    #[arg(long)]
    pub supervised: bool,
    /// NRI: number of edge types K (3 = none / toward tip / toward base).
    #[arg(long, default_value_t = 2)]
    pub edge_types: usize,
    /// Training data set (.smg).
    #[arg(long)]
    pub train: PathBuf,
    /// Validation data set (.smg), for early stopping and model selection.
    #[arg(long)]
    pub valid: PathBuf,
    /// Maximum epochs.
    #[arg(long, default_value_t = 200)]
    pub epochs: usize,
    /// Hidden width.
    #[arg(long, default_value_t = 256)]
    pub hidden: usize,
    /// Mini-batch size.
    #[arg(long, default_value_t = 32)]
    pub batch_size: usize,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    /// Early-stopping patience in epochs (0: none).
    #[arg(long, default_value_t = 20)]
    pub patience: usize,
    /// Steps predicted in training.
    #[arg(long, default_value_t = 10)]
    pub prediction_steps: usize,
    /// Context frames before the predicted ones (models use their own burn-in out of these:
    /// LSTM 50, NRI-rnn 5, LINEAR/MLP their 5–6 input frames).
    #[arg(long, default_value_t = 50)]
    pub context: usize,
    /// NRI encoder frames (frames 0 .. N of each sample; at most --context).
    #[arg(long, default_value_t = 50)]
    pub encoder_frames: usize,
    /// Distance between training window starts.
    #[arg(long, default_value_t = 5)]
    pub stride: usize,
    /// Seed of initialisation, shuffling and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A JSON file merged into the family's own configuration (see docs/experiments.md).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// Loads a `.smg` data set, with a hint for NumPy files.
pub fn load_data(path: &Path, flag: &str) -> anyhow::Result<Dataset> {
    if path.extension().is_some_and(|e| e == "npy") || path.is_dir() {
        bail!(
            "{flag} {}: expected a .smg data set; import NumPy files first with `smg data import-npy`",
            path.display()
        );
    }
    Dataset::load(path).with_context(|| format!("{flag}: loading {}", path.display()))
}

/// Runs `smg train`.
pub fn run(a: TrainArgs) -> anyhow::Result<()> {
    if a.edge_types < 2 {
        bail!("--edge-types {}: expected at least 2", a.edge_types);
    }
    if a.encoder_frames > a.context {
        bail!(
            "--encoder-frames {}: expected at most --context {} (the encoder must not see predicted frames)",
            a.encoder_frames,
            a.context
        );
    }
    let kind = a.model.kind();
    if !kind.is_nri() && (a.supervised || a.edge_types != 2) {
        bail!("--supervised and --edge-types apply to nri-mlp and nri-rnn only");
    }
    let extra = match &a.config {
        None => serde_json::Map::new(),
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("reading --config {}", p.display()))?;
            match serde_json::from_str(&text)
                .with_context(|| format!("--config {}: expected a JSON object", p.display()))?
            {
                serde_json::Value::Object(m) => m,
                other => bail!(
                    "--config {}: expected a JSON object, found {other}",
                    p.display()
                ),
            }
        }
    };
    let settings = FamilySettings {
        hidden: a.hidden,
        epochs: a.epochs,
        batch_size: a.batch_size,
        lr: a.lr,
        patience: (a.patience > 0).then_some(a.patience),
        // One model, not a profile's rows: its dropouts come from --config
        // (`{"model": {"dropout": …, "encoder_dropout": …}}`).
        supervised_encoder_dropout: None,
        extra,
    };
    let train = crate::train::load_data(&a.train, "--train")?;
    let valid = crate::train::load_data(&a.valid, "--valid")?;
    let spec = ModelSpec::new(kind, a.supervised, a.edge_types, a.prediction_steps);
    eprintln!(
        "training {} on {} ({})",
        spec.label(),
        a.train.display(),
        train.dims().describe()
    );
    let rec = standalone::train(
        &train,
        &valid,
        &[&a.train, &a.valid],
        &TrainOptions {
            spec,
            settings,
            context: a.context,
            encoder_frames: a.encoder_frames,
            stride: a.stride,
            seed: a.seed,
            out: a.out.clone(),
            progress: true,
        },
    )
    .with_context(|| format!("training {}", a.model.kind().name()))?;
    println!(
        "{}: {} parameters, {} epochs (best {}), {:.1} s → {}",
        rec.spec.label(),
        rec.params,
        rec.fit.epochs_done,
        rec.fit
            .best_epoch
            .map_or("—".to_string(), |e| e.to_string()),
        rec.fit.seconds,
        a.out.display()
    );
    Ok(())
}
