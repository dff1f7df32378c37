//! Checkpoints: parameters, buffers, optimiser and training state behind a checked header,
//! written atomically.
//!
//! File layout (little endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `SMGCKPT\0` |
//! | 4 | format version ([`FORMAT_VERSION`]; version 1, without [`TrainState::seconds`] and [`TrainState::settings`], and version 2, without the settings, still read) |
//! | 8 | architecture hash (model configuration + parameter layout) |
//! | 8 | payload length in bytes |
//! | 8 | FNV-1a 64 checksum of the payload |
//! | … | payload: [`Checkpoint`] encoded with bincode (standard configuration) |

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::NnError;
use crate::optim::{Optimizer, StepLr};
use crate::store::{Kind, ParamStore};
use crate::train::{OptimizerConfig, TrainConfig};

/// Magic string at the start of every checkpoint.
pub const MAGIC: &[u8; 8] = b"SMGCKPT\0";
/// Current checkpoint format version. Version 2 added [`TrainState::seconds`], version 3
/// [`TrainState::settings`]; older files still load (a version-1 file's completed epochs count
/// 0 s, and the settings of either are not known, so not checked, when it is resumed).
pub const FORMAT_VERSION: u32 = 3;
/// The oldest format version [`Checkpoint::from_bytes`] still reads.
pub const OLDEST_FORMAT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 8 + 8 + 8;

/// FNV-1a, 64 bit: a small, stable, dependency-free hash for headers and checksums.
#[derive(Clone, Copy, Debug)]
pub struct Fnv(u64);

impl Default for Fnv {
    fn default() -> Self {
        Self::new()
    }
}

impl Fnv {
    /// A fresh hasher.
    pub fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    /// Feeds bytes.
    pub fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    /// The hash so far.
    pub fn finish(&self) -> u64 {
        self.0
    }
    /// Hash of one byte string.
    pub fn hash(bytes: &[u8]) -> u64 {
        let mut h = Self::new();
        h.write(bytes);
        h.finish()
    }
}

/// The architecture hash of a model: its configuration (any stable textual description, e.g.
/// the `Debug` or JSON form of its config struct) combined with the store's parameter layout.
pub fn architecture_hash<T: smg_autodiff::Scalar>(config: &str, store: &ParamStore<T>) -> u64 {
    let mut h = Fnv::new();
    h.write(config.as_bytes());
    h.write(&store.layout_hash().to_le_bytes());
    h.finish()
}

/// One stored tensor.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct NamedTensor {
    /// Stable name.
    pub name: String,
    /// Parameter or buffer.
    pub kind: Kind,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Column-major values.
    pub data: Vec<f32>,
}

/// Snapshot of every tensor of a store, in id order.
pub fn snapshot(store: &ParamStore<f32>) -> Vec<NamedTensor> {
    store
        .ids()
        .map(|id| {
            let m = store.value(id);
            let mut data = Vec::with_capacity(m.nrows() * m.ncols());
            for j in 0..m.ncols() {
                data.extend_from_slice(m.col_as_slice(j));
            }
            NamedTensor {
                name: store.name(id).to_string(),
                kind: store.kind(id),
                rows: m.nrows(),
                cols: m.ncols(),
                data,
            }
        })
        .collect()
}

/// Writes `tensors` into `store`, checking that names, kinds and shapes match exactly.
/// `path` is only used in error messages. Nothing is written unless everything matches.
pub fn restore(
    store: &mut ParamStore<f32>,
    tensors: &[NamedTensor],
    path: &Path,
) -> Result<(), NnError> {
    let mismatch = |name: &str, message: String| NnError::ParamMismatch {
        path: path.to_path_buf(),
        name: name.to_string(),
        message,
    };
    if tensors.len() != store.len() {
        return Err(mismatch(
            "*",
            format!(
                "checkpoint holds {} tensors, model has {}",
                tensors.len(),
                store.len()
            ),
        ));
    }
    for (id, t) in store.ids().zip(tensors) {
        let m = store.value(id);
        if t.name != store.name(id) {
            return Err(mismatch(
                &t.name,
                format!("expected tensor `{}` at this position", store.name(id)),
            ));
        }
        if t.kind != store.kind(id) || t.rows != m.nrows() || t.cols != m.ncols() {
            return Err(mismatch(
                &t.name,
                format!(
                    "expected {:?} {}x{}, found {:?} {}x{}",
                    store.kind(id),
                    m.nrows(),
                    m.ncols(),
                    t.kind,
                    t.rows,
                    t.cols
                ),
            ));
        }
        if t.data.len() != t.rows * t.cols {
            return Err(mismatch(
                &t.name,
                format!("{} values for a {}x{} tensor", t.data.len(), t.rows, t.cols),
            ));
        }
    }
    for (id, t) in store.ids().collect::<Vec<_>>().into_iter().zip(tensors) {
        let m = store.value_mut(id);
        for j in 0..t.cols {
            m.col_as_slice_mut(j)
                .copy_from_slice(&t.data[j * t.rows..(j + 1) * t.rows]);
        }
    }
    Ok(())
}

/// Training-loop state needed to resume exactly.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Epochs completed.
    pub epochs_done: usize,
    /// Mean training loss of each completed epoch.
    pub train_losses: Vec<f64>,
    /// Validation loss after each completed epoch.
    pub valid_losses: Vec<f64>,
    /// Best validation loss so far.
    pub best_valid: f64,
    /// Epoch (0-based) of the best validation loss.
    pub best_epoch: Option<usize>,
    /// Epochs since the last improvement.
    pub bad_epochs: usize,
    /// Whether early stopping has ended training.
    pub stopped: bool,
    /// The tensors of the best model so far.
    pub best: Vec<NamedTensor>,
    /// Wall-clock seconds of the completed epochs (training and validation), summed over every
    /// process that ran them: a resumed training keeps counting. 0 for the epochs of a
    /// version-1 checkpoint, which did not record it.
    pub seconds: f64,
    /// The settings the training ran with, which a resumed training must share (`None` in a
    /// checkpoint of format 1 or 2, which did not record them).
    pub settings: Option<ResumeSettings>,
}

/// The training settings a resumed training must share with the one that wrote its
/// checkpoint ([`crate::train`] refuses others with [`NnError::ResumeMismatch`]). With any of
/// them changed, the resumed epochs would continue another training from this one's state —
/// Adam's moments, the epoch count of the learning-rate schedule, the shuffling stream, the
/// best model so far — and the result would be reproducible by neither. The epoch budget,
/// the patience, the progress bar and `max_epochs_this_run` are not among them: they may
/// change between runs (a larger budget continues a training that has not stopped early; one
/// that stopped early stays stopped, whatever the new patience).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ResumeSettings {
    /// [`TrainConfig::batch_size`].
    pub batch_size: usize,
    /// [`TrainConfig::seed`].
    pub seed: u64,
    /// [`TrainConfig::optimizer`].
    pub optimizer: OptimizerConfig,
    /// [`TrainConfig::step_lr`].
    pub step_lr: Option<StepLr>,
    /// [`TrainConfig::clip_norm`].
    pub clip_norm: Option<f64>,
    /// Batch shards ([`crate::train_sharded`]; 1 for [`crate::train`]).
    pub shards: usize,
    /// Training examples of the task ([`crate::Task::num_train`]): another count is another
    /// data set (the validation set and the examples' contents are not seen by the loop).
    pub train_examples: usize,
}

impl ResumeSettings {
    /// The settings of a training with `cfg`, `shards` batch shards and `train_examples`
    /// training examples.
    pub fn of(cfg: &TrainConfig, shards: usize, train_examples: usize) -> Self {
        Self {
            batch_size: cfg.batch_size,
            seed: cfg.seed,
            optimizer: cfg.optimizer,
            step_lr: cfg.step_lr,
            clip_norm: cfg.clip_norm,
            shards,
            train_examples,
        }
    }

    /// The first setting in which `self` and `other` differ: its name, `self`'s value and
    /// `other`'s (`None` if they agree). Floating-point values compare by their bits.
    pub fn first_difference(&self, other: &Self) -> Option<(&'static str, String, String)> {
        let bits = |o: &OptimizerConfig| match *o {
            OptimizerConfig::Adam { lr, weight_decay } => (0, lr.to_bits(), weight_decay.to_bits()),
            OptimizerConfig::Sgd { lr } => (1, lr.to_bits(), 0),
        };
        let lr_bits = |s: &Option<StepLr>| s.map(|s| (s.step_size, s.gamma.to_bits()));
        let fields: [(&'static str, bool, String, String); 7] = [
            (
                "batch_size",
                self.batch_size == other.batch_size,
                self.batch_size.to_string(),
                other.batch_size.to_string(),
            ),
            (
                "seed",
                self.seed == other.seed,
                self.seed.to_string(),
                other.seed.to_string(),
            ),
            (
                "optimizer",
                bits(&self.optimizer) == bits(&other.optimizer),
                format!("{:?}", self.optimizer),
                format!("{:?}", other.optimizer),
            ),
            (
                "step_lr",
                lr_bits(&self.step_lr) == lr_bits(&other.step_lr),
                format!("{:?}", self.step_lr),
                format!("{:?}", other.step_lr),
            ),
            (
                "clip_norm",
                self.clip_norm.map(f64::to_bits) == other.clip_norm.map(f64::to_bits),
                format!("{:?}", self.clip_norm),
                format!("{:?}", other.clip_norm),
            ),
            (
                "shards",
                self.shards == other.shards,
                self.shards.to_string(),
                other.shards.to_string(),
            ),
            (
                "train_examples",
                self.train_examples == other.train_examples,
                self.train_examples.to_string(),
                other.train_examples.to_string(),
            ),
        ];
        fields
            .into_iter()
            .find(|(_, same, _, _)| !same)
            .map(|(name, _, a, b)| (name, a, b))
    }
}

impl TrainState {
    /// Checks the invariants the training loop keeps: one training and one validation loss per
    /// completed epoch, the best epoch among them with its loss, the epochs since it counted,
    /// and a finite, non-negative time. Returns the first field that disagrees.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let n = self.epochs_done;
        for (field, len) in [
            ("train_losses", self.train_losses.len()),
            ("valid_losses", self.valid_losses.len()),
        ] {
            if len != n {
                return Err((field, format!("{len} losses for {n} completed epochs")));
            }
        }
        let since_best = match self.best_epoch {
            Some(b) if b >= n => {
                return Err(("best_epoch", format!("{b}, but only {n} epochs are done")));
            }
            Some(b) => {
                if self.best_valid.to_bits() != self.valid_losses[b].to_bits() {
                    return Err((
                        "best_valid",
                        format!(
                            "{:e}, but epoch {b}'s validation loss is {:e}",
                            self.best_valid, self.valid_losses[b]
                        ),
                    ));
                }
                n - 1 - b
            }
            None => {
                if self.best_valid != f64::INFINITY {
                    return Err((
                        "best_valid",
                        format!("{:e} without a best epoch (expected inf)", self.best_valid),
                    ));
                }
                n
            }
        };
        if self.bad_epochs != since_best {
            return Err((
                "bad_epochs",
                format!(
                    "{}, but {since_best} epochs followed the best one",
                    self.bad_epochs
                ),
            ));
        }
        if !(self.seconds.is_finite() && self.seconds >= 0.0) {
            return Err((
                "seconds",
                format!("{} (expected a finite time ≥ 0)", self.seconds),
            ));
        }
        Ok(())
    }
}

/// [`TrainState`] as format version 2 encoded it (no `settings`).
#[derive(Deserialize)]
struct TrainStateV2 {
    epochs_done: usize,
    train_losses: Vec<f64>,
    valid_losses: Vec<f64>,
    best_valid: f64,
    best_epoch: Option<usize>,
    bad_epochs: usize,
    stopped: bool,
    best: Vec<NamedTensor>,
    seconds: f64,
}

/// [`Checkpoint`] as format version 2 encoded it.
#[derive(Deserialize)]
struct CheckpointV2 {
    epoch: usize,
    tensors: Vec<NamedTensor>,
    optimizer: Option<Optimizer>,
    train: Option<TrainStateV2>,
}

impl From<CheckpointV2> for Checkpoint {
    fn from(c: CheckpointV2) -> Self {
        Checkpoint {
            epoch: c.epoch,
            tensors: c.tensors,
            optimizer: c.optimizer,
            train: c.train.map(|t| TrainState {
                epochs_done: t.epochs_done,
                train_losses: t.train_losses,
                valid_losses: t.valid_losses,
                best_valid: t.best_valid,
                best_epoch: t.best_epoch,
                bad_epochs: t.bad_epochs,
                stopped: t.stopped,
                best: t.best,
                seconds: t.seconds,
                settings: None,
            }),
        }
    }
}

/// [`TrainState`] as format version 1 encoded it (no `seconds`).
#[derive(Deserialize)]
struct TrainStateV1 {
    epochs_done: usize,
    train_losses: Vec<f64>,
    valid_losses: Vec<f64>,
    best_valid: f64,
    best_epoch: Option<usize>,
    bad_epochs: usize,
    stopped: bool,
    best: Vec<NamedTensor>,
}

/// [`Checkpoint`] as format version 1 encoded it.
#[derive(Deserialize)]
struct CheckpointV1 {
    epoch: usize,
    tensors: Vec<NamedTensor>,
    optimizer: Option<Optimizer>,
    train: Option<TrainStateV1>,
}

impl From<CheckpointV1> for CheckpointV2 {
    fn from(c: CheckpointV1) -> Self {
        CheckpointV2 {
            epoch: c.epoch,
            tensors: c.tensors,
            optimizer: c.optimizer,
            train: c.train.map(|t| TrainStateV2 {
                epochs_done: t.epochs_done,
                train_losses: t.train_losses,
                valid_losses: t.valid_losses,
                best_valid: t.best_valid,
                best_epoch: t.best_epoch,
                bad_epochs: t.bad_epochs,
                stopped: t.stopped,
                best: t.best,
                seconds: 0.0,
            }),
        }
    }
}

/// Everything a checkpoint holds.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Checkpoint {
    /// Epochs completed when it was written.
    pub epoch: usize,
    /// All parameters and buffers (running statistics).
    pub tensors: Vec<NamedTensor>,
    /// Optimiser state, if saved.
    pub optimizer: Option<Optimizer>,
    /// Training-loop state, if saved by the training loop.
    pub train: Option<TrainState>,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> NnError + '_ {
    move |source| NnError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, flushed to
/// disk, then renamed over the target, and the directory synced (best effort). A crash leaves
/// either the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "checkpoint".into());
    // Unique per process and call (two threads writing the same path shared one temporary
    // file), and a new file only: never written through a link or into an existing file (a
    // name left by a killed process with the same pid is skipped).
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let mut attempt = 0;
    let (tmp, mut f) = loop {
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = dir.join(format!(".{file_name}.tmp-{}-{n}", std::process::id()));
        match fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => break (tmp, f),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 64 => {
                attempt += 1;
            }
            Err(e) => return Err(io(&tmp)(e)),
        }
    };
    let result = (|| {
        f.write_all(bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        drop(f);
        fs::rename(&tmp, path).map_err(io(path))?;
        sync_dir(&dir);
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Flushes `dir`'s entries (the rename just made) to disk, so that after a power loss the
/// new file is there rather than the old one. Best effort: a file system that cannot sync a
/// directory has still made the rename, which is what atomicity needs.
fn sync_dir(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

/// Decodes a bincode payload (standard configuration, serde) with a bound on the memory the
/// decoder may reserve for what the payload announces.
///
/// bincode reserves a string's bytes before reading them, so an unchecked length in a crafted
/// file (one whose checksum was recomputed) would make it ask for terabytes and abort the
/// process. Its limit counts the in-memory size of everything decoded; a valid payload decodes
/// to at most 8 bytes per byte it holds (a one-byte varint becomes a `u64`), so 8 × its length
/// refuses nothing valid. The limit is a type parameter of bincode's configuration, hence the
/// ladder of powers of four: at most 32 × the payload's size is ever reserved (untouched
/// virtual memory, freed when the read fails). (smg-data's `.smg` reader has the same guard.)
fn decode_bounded<T: serde::de::DeserializeOwned>(
    payload: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    let need = payload.len().saturating_mul(8);
    macro_rules! ladder {
        ($($k:literal)*) => {
            $(
                if need <= 1usize << $k {
                    let config = bincode::config::standard().with_limit::<{ 1usize << $k }>();
                    return bincode::serde::decode_from_slice(payload, config);
                }
            )*
        };
    }
    ladder!(12 14 16 18 20 22 24 26 28 30 32 34 36 38 40 42 44 46 48 50 52 54 56 58 60 62);
    Err(bincode::error::DecodeError::LimitExceeded)
}

impl Checkpoint {
    /// Encodes the checkpoint with its header.
    pub fn to_bytes(&self, arch_hash: u64, path: &Path) -> Result<Vec<u8>, NnError> {
        let payload =
            bincode::serde::encode_to_vec(self, bincode::config::standard()).map_err(|e| {
                NnError::Codec {
                    path: path.to_path_buf(),
                    message: e.to_string(),
                }
            })?;
        let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&arch_hash.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&Fnv::hash(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        Ok(out)
    }

    /// Saves atomically to `path`.
    pub fn save(&self, path: &Path, arch_hash: u64) -> Result<(), NnError> {
        let bytes = self.to_bytes(arch_hash, path)?;
        write_atomic(path, &bytes)
    }

    /// Decodes bytes read from `path`, checking magic, version, architecture, length and
    /// checksum before decoding anything.
    pub fn from_bytes(bytes: &[u8], arch_hash: u64, path: &Path) -> Result<Self, NnError> {
        let p = || path.to_path_buf();
        let word = |off: usize| -> u64 {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[off..off + 8]);
            u64::from_le_bytes(b)
        };
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(NnError::BadMagic {
                path: p(),
                expected: String::from_utf8_lossy(MAGIC).into_owned(),
                found: String::from_utf8_lossy(&bytes[..bytes.len().min(8)]).into_owned(),
            });
        }
        if bytes.len() < HEADER_LEN {
            return Err(NnError::Truncated {
                path: p(),
                expected: HEADER_LEN as u64,
                found: bytes.len() as u64,
            });
        }
        let mut vb = [0u8; 4];
        vb.copy_from_slice(&bytes[8..12]);
        let version = u32::from_le_bytes(vb);
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(NnError::Version {
                path: p(),
                expected: FORMAT_VERSION,
                found: version,
            });
        }
        let found_arch = word(12);
        if found_arch != arch_hash {
            return Err(NnError::Architecture {
                path: p(),
                expected: arch_hash,
                found: found_arch,
            });
        }
        let len = word(20);
        let sum = word(28);
        let payload = &bytes[HEADER_LEN..];
        if (payload.len() as u64) < len {
            return Err(NnError::Truncated {
                path: p(),
                expected: len,
                found: payload.len() as u64,
            });
        }
        if payload.len() as u64 > len {
            return Err(NnError::Codec {
                path: p(),
                message: format!(
                    "{} trailing bytes after the announced {len}-byte payload",
                    payload.len() as u64 - len
                ),
            });
        }
        let actual = Fnv::hash(payload);
        if actual != sum {
            return Err(NnError::Checksum {
                path: p(),
                expected: sum,
                found: actual,
            });
        }
        let codec = |e: bincode::error::DecodeError| NnError::Codec {
            path: p(),
            message: e.to_string(),
        };
        let (ckpt, used): (Checkpoint, usize) = match version {
            1 => {
                let (v1, used): (CheckpointV1, usize) = decode_bounded(payload).map_err(codec)?;
                (CheckpointV2::from(v1).into(), used)
            }
            2 => {
                let (v2, used): (CheckpointV2, usize) = decode_bounded(payload).map_err(codec)?;
                (v2.into(), used)
            }
            _ => decode_bounded(payload).map_err(codec)?,
        };
        if used != payload.len() {
            return Err(NnError::Codec {
                path: p(),
                message: format!("payload decoded from {used} of {} bytes", payload.len()),
            });
        }
        if let Some(t) = &ckpt.train {
            let bad = |(field, message)| NnError::TrainState {
                path: p(),
                field,
                message,
            };
            t.check().map_err(bad)?;
            if ckpt.epoch != t.epochs_done {
                return Err(bad((
                    "epochs_done",
                    format!(
                        "{}, but the checkpoint is of epoch {}",
                        t.epochs_done, ckpt.epoch
                    ),
                )));
            }
        }
        Ok(ckpt)
    }

    /// Loads and checks a checkpoint written for the architecture `arch_hash`.
    pub fn load(path: &Path, arch_hash: u64) -> Result<Self, NnError> {
        let bytes = fs::read(path).map_err(io(path))?;
        Self::from_bytes(&bytes, arch_hash, path)
    }

    /// A checkpoint of a store's current tensors.
    pub fn of_store(store: &ParamStore<f32>, epoch: usize, optimizer: Option<Optimizer>) -> Self {
        Self {
            epoch,
            tensors: snapshot(store),
            optimizer,
            train: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            epoch: 3,
            tensors: vec![NamedTensor {
                name: "encoder.fc1.weight".into(),
                kind: Kind::Param,
                rows: 2,
                cols: 3,
                data: vec![0.5, -1.0, 2.0, 0.25, 3.5, -0.75],
            }],
            optimizer: None,
            train: None,
        }
    }

    #[test]
    fn train_state_invariants_are_checked() {
        let ok = TrainState {
            epochs_done: 4,
            train_losses: vec![3.0, 2.0, 1.5, 1.4],
            valid_losses: vec![2.0, 1.0, 1.2, 1.1],
            best_valid: 1.0,
            best_epoch: Some(1),
            bad_epochs: 2,
            stopped: false,
            best: Vec::new(),
            seconds: 12.5,
            settings: None,
        };
        assert_eq!(ok.check(), Ok(()));
        let none = TrainState {
            valid_losses: vec![f64::NAN; 4],
            best_valid: f64::INFINITY,
            best_epoch: None,
            bad_epochs: 4,
            ..ok.clone()
        };
        assert_eq!(none.check(), Ok(()));
        let field = |t: TrainState| t.check().unwrap_err().0;
        let mut short = ok.clone();
        short.train_losses.pop();
        assert_eq!(field(short), "train_losses");
        let mut long = ok.clone();
        long.valid_losses.push(0.5);
        assert_eq!(field(long), "valid_losses");
        let cases = [
            (
                TrainState {
                    best_epoch: Some(4),
                    ..ok.clone()
                },
                "best_epoch",
            ),
            (
                TrainState {
                    best_valid: 1.1,
                    ..ok.clone()
                },
                "best_valid",
            ),
            (
                TrainState {
                    best_epoch: None,
                    bad_epochs: 4,
                    ..ok.clone()
                },
                "best_valid",
            ),
            (
                TrainState {
                    bad_epochs: 1,
                    ..ok.clone()
                },
                "bad_epochs",
            ),
            (
                TrainState {
                    seconds: -1.0,
                    ..ok.clone()
                },
                "seconds",
            ),
            (
                TrainState {
                    seconds: f64::NAN,
                    ..ok.clone()
                },
                "seconds",
            ),
        ];
        for (t, expected) in cases {
            assert_eq!(field(t), expected);
        }
        // From a file: the error names it and the field, and the checkpoint's epoch must agree.
        let path = Path::new("state.ckpt");
        let ck = Checkpoint {
            epoch: 4,
            tensors: Vec::new(),
            optimizer: None,
            train: Some(TrainState {
                bad_epochs: 0,
                ..ok.clone()
            }),
        };
        let e = Checkpoint::from_bytes(&ck.to_bytes(1, path).unwrap(), 1, path).unwrap_err();
        assert!(
            matches!(
                e,
                NnError::TrainState {
                    field: "bad_epochs",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("state.ckpt"), "{e}");
        let ck = Checkpoint {
            epoch: 3,
            train: Some(ok.clone()),
            ..ck
        };
        let e = Checkpoint::from_bytes(&ck.to_bytes(1, path).unwrap(), 1, path).unwrap_err();
        assert!(
            matches!(
                e,
                NnError::TrainState {
                    field: "epochs_done",
                    ..
                }
            ),
            "{e}"
        );
        let ck = Checkpoint { epoch: 4, ..ck };
        assert_eq!(
            Checkpoint::from_bytes(&ck.to_bytes(1, path).unwrap(), 1, path).unwrap(),
            ck
        );
    }

    #[test]
    fn resume_settings_name_their_first_difference() {
        let cfg = TrainConfig {
            step_lr: Some(StepLr {
                step_size: 3,
                gamma: 0.5,
            }),
            clip_norm: Some(1.0),
            ..TrainConfig::default()
        };
        let a = ResumeSettings::of(&cfg, 2, 100);
        assert_eq!(a.first_difference(&a.clone()), None);
        let cases: [(ResumeSettings, &str); 8] = [
            (
                ResumeSettings {
                    batch_size: 16,
                    ..a.clone()
                },
                "batch_size",
            ),
            (
                ResumeSettings {
                    seed: 1,
                    ..a.clone()
                },
                "seed",
            ),
            (
                ResumeSettings {
                    optimizer: OptimizerConfig::Sgd { lr: 5e-4 },
                    ..a.clone()
                },
                "optimizer",
            ),
            (
                ResumeSettings {
                    optimizer: OptimizerConfig::Adam {
                        lr: 5e-4,
                        weight_decay: 1e-6,
                    },
                    ..a.clone()
                },
                "optimizer",
            ),
            (
                ResumeSettings {
                    step_lr: Some(StepLr {
                        step_size: 3,
                        gamma: 0.25,
                    }),
                    ..a.clone()
                },
                "step_lr",
            ),
            (
                ResumeSettings {
                    clip_norm: None,
                    ..a.clone()
                },
                "clip_norm",
            ),
            (
                ResumeSettings {
                    shards: 1,
                    ..a.clone()
                },
                "shards",
            ),
            (
                ResumeSettings {
                    train_examples: 99,
                    ..a.clone()
                },
                "train_examples",
            ),
        ];
        for (b, field) in cases {
            let (f, was, now) = a.first_difference(&b).unwrap();
            assert_eq!(f, field);
            assert_ne!(was, now, "{field}: the values are shown");
        }
        // The first one in the listed order.
        let both = ResumeSettings {
            seed: 5,
            shards: 1,
            ..a.clone()
        };
        assert_eq!(a.first_difference(&both).unwrap().0, "seed");
    }

    #[test]
    fn a_crafted_name_length_is_refused_without_reserving_it() {
        let (path, arch) = (Path::new("crafted.ckpt"), 7);
        let ckpt = sample();
        let bytes = ckpt.to_bytes(arch, path).unwrap();
        let name = b"encoder.fc1.weight";
        let payload = &bytes[HEADER_LEN..];
        let at = payload
            .windows(name.len() + 1)
            .position(|w| w[0] as usize == name.len() && &w[1..] == name)
            .unwrap();
        let craft = |len: u64| {
            let mut p = payload[..at].to_vec();
            p.push(0xfd);
            p.extend_from_slice(&len.to_le_bytes());
            p.extend_from_slice(&payload[at + 1..]);
            let mut out = bytes[..HEADER_LEN].to_vec();
            out[20..28].copy_from_slice(&(p.len() as u64).to_le_bytes());
            out[28..36].copy_from_slice(&Fnv::hash(&p).to_le_bytes());
            out.extend_from_slice(&p);
            out
        };
        // With the name's own length the crafted file is the original checkpoint.
        assert_eq!(
            Checkpoint::from_bytes(&craft(name.len() as u64), arch, path).unwrap(),
            ckpt
        );
        // Without the decoder's limit a terabyte-long name would abort the process.
        for len in [1u64 << 40, u64::MAX >> 1, 5_000] {
            match Checkpoint::from_bytes(&craft(len), arch, path) {
                Err(e @ NnError::Codec { .. }) => {
                    assert!(e.to_string().contains("crafted.ckpt"), "{e}")
                }
                other => panic!("{len}: {other:?}"),
            }
        }
    }
}
