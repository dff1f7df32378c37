//! The NRI springs benchmark check: unsupervised NRI with the MLP decoder must recover the
//! springs' interaction graph (the published 5-ball edge accuracy is 99.9 %).

use serde::{Deserialize, Serialize};
use smg_data::{Dataset, SpringsConfig, SpringsSplit, WindowSpec, generate_springs};
use smg_nn::{OptimizerConfig, StepLr, TrainConfig, TrainReport};

use crate::config::{DecoderKind, NriConfig, Supervision};
use crate::error::GnnError;
use crate::graph::{endpoints, num_edges};
use crate::model::Nri;
use crate::train::{NriTrainConfig, fit_with};

/// Settings of the springs check. Defaults: 5 balls, 49 frames, a reduced training set
/// (20,000 trajectories, 36 epochs, the learning rate halved every 12 epochs),
/// NRI's architecture (K = 2, τ 0.5, σ² 5e−5, the reference encoder with hidden 256) with a
/// narrower MLP decoder (hidden 64: the same accuracy per epoch as the reference's 256 in
/// half the time, see `docs/validation.md`) and `skip_first`, which pins the meaning of the
/// edge types (without it training stalls at chance for many epochs, as the reference's users
/// report).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpringsCheck {
    /// Balls.
    pub balls: usize,
    /// Training trajectories.
    pub train: usize,
    /// Validation trajectories.
    pub valid: usize,
    /// Test trajectories.
    pub test: usize,
    /// Epochs.
    pub epochs: usize,
    /// Hidden size of the encoder (and of the decoder unless `decoder_hidden` is set).
    pub hidden: usize,
    /// Hidden size of the decoder's message and output MLPs (default 64; the reference: 256);
    /// `None`: `hidden`. A settings file without this field (written before it existed) means
    /// `None`, whatever the default.
    #[serde(default)]
    pub decoder_hidden: Option<usize>,
    /// Mini-batch size: decoder windows (default 32), or trajectories when
    /// `group_by_sample` (each brings its 4 windows).
    pub batch_size: usize,
    /// Batches of whole trajectories, each encoded once for its 4 decoder windows (as the
    /// reference NRI encodes each trajectory once), instead of independent windows each
    /// encoded on its own: the same loss with a quarter of the encoder's work, ≈ 1.7× faster
    /// per epoch, but with fewer distinct trajectories per batch it learns more slowly per
    /// epoch (measured in `docs/validation.md`). Default `false`.
    #[serde(default)]
    pub group_by_sample: bool,
    /// Parallel batch shards.
    pub shards: usize,
    /// Adam learning rate (the reference's 5e−4).
    pub lr: f64,
    /// Epochs between halvings of the learning rate (the reference: 200, i.e. never within
    /// a short budget; the check: 12; 0 = never).
    pub lr_decay_every: usize,
    /// Seed of data and training.
    pub seed: u64,
    /// Required permutation-invariant edge accuracy.
    pub required_accuracy: f64,
    /// Checkpoint file written after every epoch; an interrupted check resumes from it
    /// (the data are regenerated bit for bit from the seed). `None`: no checkpoint.
    pub checkpoint: Option<std::path::PathBuf>,
}

impl Default for SpringsCheck {
    fn default() -> Self {
        Self {
            balls: 5,
            train: 20000,
            valid: 500,
            test: 1000,
            epochs: 36,
            hidden: 256,
            decoder_hidden: Some(64),
            batch_size: 32,
            group_by_sample: false,
            shards: 2,
            lr: 5e-4,
            lr_decay_every: 12,
            seed: 42,
            required_accuracy: 0.99,
            checkpoint: None,
        }
    }
}

/// Result of the springs check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpringsReport {
    /// Settings used.
    pub settings: SpringsCheck,
    /// Edge accuracy with the types as labelled (type 1 = spring).
    pub edge_accuracy: f64,
    /// Edge accuracy under the better of the two labellings.
    pub edge_accuracy_perm: f64,
    /// Whether `edge_accuracy_perm ≥ required_accuracy`.
    pub passed: bool,
    /// Edge accuracy (best-of-two labelling) on the validation split after every epoch run
    /// by this call (a resumed check starts at the checkpoint's epoch) — the learning curve
    /// that shows how many epochs the check needs.
    pub valid_accuracy: Vec<f64>,
    /// Training history.
    pub training: TrainReport,
    /// Wall time, seconds.
    pub seconds: f64,
}

/// Decoder windows per trajectory in the check: 10 predicted frames from each of frames 0, 10,
/// 20 and 30 of the 49 (one context frame each).
pub const WINDOWS_PER_TRAJECTORY: usize = 4;

/// The NRI training configuration of the check.
pub fn springs_train_config(c: &SpringsCheck) -> NriTrainConfig {
    NriTrainConfig {
        model: NriConfig {
            edge_types: 2,
            encoder_hidden: c.hidden,
            decoder_hidden: c.decoder_hidden.unwrap_or(c.hidden),
            decoder: DecoderKind::Mlp,
            skip_first: true,
            supervision: Supervision::Unsupervised,
            init_seed: c.seed,
            batch_shards: c.shards,
            ..NriConfig::default()
        },
        encoder_start: 0,
        encoder_frames: 49,
        context: 1,
        prediction_steps: 10,
        first_start: 0,
        stride: 10,
        max_windows_per_sample: None,
        group_by_sample: c.group_by_sample,
        train: TrainConfig {
            epochs: c.epochs,
            batch_size: c.batch_size,
            seed: c.seed,
            patience: None,
            optimizer: OptimizerConfig::Adam {
                lr: c.lr,
                weight_decay: 0.0,
            },
            step_lr: StepLr::new(c.lr_decay_every, 0.5).ok(),
            checkpoint: c.checkpoint.clone(),
            ..TrainConfig::default()
        },
    }
}

/// Edge accuracy of `model` on `test` (49-frame windows), fixed and best-of-two labelling.
pub fn springs_accuracy(model: &Nri, test: &Dataset) -> Result<(f64, f64), GnnError> {
    let spec = WindowSpec {
        encoder: Some(smg_data::FrameRange::new(0, 49)),
        ..WindowSpec::new(1, 1)
    };
    let windows = spec.windows(test)?;
    let n = test.dims().nodes;
    let edges = test
        .edges()
        .ok_or_else(|| GnnError::Data("the springs test set has no edges".into()))?;
    let (mut right, mut total) = (0usize, 0usize);
    for chunk in windows.chunks(256) {
        let batch = test.forecast_batch(&spec, chunk)?;
        let pred = model.infer_graph(&batch.input)?.argmax();
        for (bi, w) in chunk.iter().enumerate() {
            for k in 0..num_edges(n) {
                let (i, j) = endpoints(n, k);
                let truth = (edges[w.sample * n * n + i * n + j] != 0) as usize;
                right += (pred[bi * num_edges(n) + k] == truth) as usize;
                total += 1;
            }
        }
    }
    let acc = right as f64 / total.max(1) as f64;
    Ok((acc, acc.max(1.0 - acc)))
}

/// What [`springs_check_with`] reports after each epoch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpringsEpoch {
    /// Epoch just finished (1-based).
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Training loss of the epoch.
    pub train_loss: f64,
    /// Validation loss.
    pub valid_loss: f64,
    /// Edge accuracy on the validation split (best-of-two labelling).
    pub valid_accuracy: f64,
    /// Seconds since the check started.
    pub seconds: f64,
}

/// Generates the springs data (normalised with the training set's statistics), trains, and
/// measures the edge accuracy on the test split.
pub fn springs_check(c: &SpringsCheck) -> Result<SpringsReport, GnnError> {
    springs_check_with(c, &|_| {})
}

/// [`springs_check`], calling `progress` after every epoch (the CLI prints it).
pub fn springs_check_with(
    c: &SpringsCheck,
    progress: &(dyn Fn(&SpringsEpoch) + Sync),
) -> Result<SpringsReport, GnnError> {
    let t0 = std::time::Instant::now();
    // Without test edges every labelling scores 0 and its complement 1: the check would pass.
    for (field, value) in [("train", c.train), ("valid", c.valid), ("test", c.test)] {
        if value == 0 {
            return Err(GnnError::Config {
                field,
                value: "0".into(),
                expected: "at least 1 trajectory",
            });
        }
    }
    if !(0.0..=1.0).contains(&c.required_accuracy) {
        return Err(GnnError::Config {
            field: "required_accuracy",
            value: c.required_accuracy.to_string(),
            expected: "an accuracy in [0, 1]",
        });
    }
    guard_checkpoint(c)?;
    let cfg = SpringsConfig {
        balls: c.balls,
        ..SpringsConfig::default()
    };
    let mut train = generate_springs(&cfg, SpringsSplit::Train, c.train, 5000, c.seed, None)?;
    let valid = generate_springs(&cfg, SpringsSplit::Valid, c.valid, 5000, c.seed, None)?;
    let test = generate_springs(&cfg, SpringsSplit::Test, c.test, 5000, c.seed, None)?;
    train.fit_normalisation()?;
    let norm = train.normalisation().cloned();
    let normalise = |mut d: Dataset| -> Result<Dataset, GnnError> {
        d.set_normalisation(norm.clone())?;
        Ok(d.to_normalised()?)
    };
    let train = train.to_normalised()?;
    let (valid, test) = (normalise(valid)?, normalise(test)?);
    let curve = std::sync::Mutex::new(Vec::new());
    let observe = |m: &Nri, end: &smg_nn::EpochEnd<'_>| {
        // A failed measurement is recorded as NaN rather than aborting the training.
        let acc = springs_accuracy(m, &valid).map_or(f64::NAN, |a| a.1);
        if let Ok(mut v) = curve.lock() {
            v.push(acc);
        }
        progress(&SpringsEpoch {
            epoch: end.epoch + 1,
            epochs: end.epochs,
            train_loss: end.train_loss,
            valid_loss: end.valid_loss,
            valid_accuracy: acc,
            seconds: t0.elapsed().as_secs_f64(),
        });
    };
    let (model, training) = fit_with(&train, &valid, &springs_train_config(c), &observe)?;
    let valid_accuracy = curve.into_inner().unwrap_or_default();
    let (edge_accuracy, edge_accuracy_perm) = springs_accuracy(&model, &test)?;
    Ok(SpringsReport {
        settings: c.clone(),
        edge_accuracy,
        edge_accuracy_perm,
        passed: edge_accuracy_perm >= c.required_accuracy,
        valid_accuracy,
        training,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// The file beside a check's checkpoint that records the settings it was started with.
pub fn checkpoint_settings_path(checkpoint: &std::path::Path) -> std::path::PathBuf {
    let mut name = checkpoint.as_os_str().to_owned();
    name.push(".settings.json");
    std::path::PathBuf::from(name)
}

/// A resumed check must be the same check: the settings that shape the data and the training
/// (everything but `epochs`, which may be extended, the threshold and the path) are written
/// beside a new checkpoint and compared when an existing one is resumed.
fn guard_checkpoint(c: &SpringsCheck) -> Result<(), GnnError> {
    let Some(ck) = &c.checkpoint else {
        return Ok(());
    };
    let sidecar = checkpoint_settings_path(ck);
    let identity = |c: &SpringsCheck| SpringsCheck {
        epochs: 0,
        required_accuracy: 0.0,
        checkpoint: None,
        ..c.clone()
    };
    let file_err = |path: &std::path::Path, message: String| GnnError::File {
        path: path.to_path_buf(),
        message,
    };
    if ck.exists() {
        // Whatever is there must be a checkpoint before anything advises deleting it.
        let mut head = [0u8; 8];
        let is_checkpoint = std::fs::File::open(ck)
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut head))
            .is_ok()
            && &head == smg_nn::checkpoint::MAGIC;
        if !is_checkpoint {
            return Err(file_err(
                ck,
                "exists and is not an smg checkpoint; --checkpoint must name a new file or one \
                 an earlier `smg check springs` wrote"
                    .into(),
            ));
        }
        let text = std::fs::read_to_string(&sidecar).map_err(|e| {
            file_err(
                &sidecar,
                format!(
                    "cannot read the settings of the existing checkpoint {} ({e}); \
                     delete the checkpoint to start afresh",
                    ck.display()
                ),
            )
        })?;
        let was: SpringsCheck = serde_json::from_str(&text)
            .map_err(|e| file_err(&sidecar, format!("not a springs-check settings file: {e}")))?;
        if identity(&was) != identity(c) {
            let a = serde_json::to_value(identity(&was)).unwrap_or_default();
            let b = serde_json::to_value(identity(c)).unwrap_or_default();
            let differ: Vec<String> = a
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| b.get(k.as_str()) != Some(*v))
                .map(|(k, v)| {
                    format!(
                        "{k}: checkpoint {v}, now {}",
                        b.get(k.as_str()).unwrap_or(&serde_json::Value::Null)
                    )
                })
                .collect();
            return Err(file_err(
                ck,
                format!(
                    "this checkpoint belongs to a check with other settings ({}); \
                     use the same options or delete it",
                    differ.join("; ")
                ),
            ));
        }
        Ok(())
    } else {
        let text = serde_json::to_string_pretty(&identity(c))
            .map_err(|e| file_err(&sidecar, e.to_string()))?;
        if let Some(dir) = sidecar.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| file_err(dir, e.to_string()))?;
        }
        smg_nn::checkpoint::write_atomic(&sidecar, text.as_bytes())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_check_that_could_not_fail_is_refused() {
        for c in [
            SpringsCheck {
                test: 0,
                ..SpringsCheck::default()
            },
            SpringsCheck {
                train: 0,
                ..SpringsCheck::default()
            },
            SpringsCheck {
                required_accuracy: f64::NAN,
                ..SpringsCheck::default()
            },
        ] {
            let e = springs_check(&c).unwrap_err().to_string();
            assert!(e.contains("invalid NRI configuration"), "{e}");
        }
    }

    #[test]
    fn a_checkpoint_path_holding_another_file_is_refused_without_advising_deletion() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("train.smg");
        std::fs::write(&data, b"SMGDATA\0 the user's data set").unwrap();
        let c = SpringsCheck {
            checkpoint: Some(data.clone()),
            ..SpringsCheck::default()
        };
        let e = guard_checkpoint(&c).unwrap_err().to_string();
        assert!(
            e.contains("not an smg checkpoint") && !e.contains("delete"),
            "{e}"
        );
        assert_eq!(
            std::fs::read(&data).unwrap(),
            b"SMGDATA\0 the user's data set"
        );
        // A new path is fine (its settings are written beside it).
        let fresh = SpringsCheck {
            checkpoint: Some(dir.path().join("new.ckpt")),
            ..SpringsCheck::default()
        };
        assert!(guard_checkpoint(&fresh).is_ok());
    }
}
