//! Errors of smg-nn.

use std::path::PathBuf;

/// Everything that can go wrong in smg-nn with input a user controls.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// Two parameters registered under one name.
    #[error("parameter name `{0}` is registered twice")]
    DuplicateName(String),
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file does not start with the checkpoint magic string.
    #[error("{path}: not an smg checkpoint (expected magic {expected:?}, found {found:?})")]
    BadMagic {
        /// The file.
        path: PathBuf,
        /// The magic string expected.
        expected: String,
        /// What the file starts with.
        found: String,
    },
    /// The checkpoint was written by another format version.
    #[error("{path}: checkpoint format version {found}, this build reads versions 1 to {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// The newest version this build reads (it reads every version from 1 up to it).
        expected: u32,
        /// Version in the file.
        found: u32,
    },
    /// The checkpoint belongs to another model architecture or configuration.
    #[error(
        "{path}: checkpoint is for another architecture (architecture hash {found:016x}, this model has {expected:016x})"
    )]
    Architecture {
        /// The file.
        path: PathBuf,
        /// Hash of the model loading it.
        expected: u64,
        /// Hash stored in the file.
        found: u64,
    },
    /// The file is shorter than its header says.
    #[error(
        "{path}: truncated checkpoint: header announces {expected} payload bytes, file holds {found}"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Payload bytes announced.
        expected: u64,
        /// Payload bytes present.
        found: u64,
    },
    /// The payload does not match its checksum.
    #[error("{path}: corrupted checkpoint: checksum {found:016x}, header says {expected:016x}")]
    Checksum {
        /// The file.
        path: PathBuf,
        /// Checksum in the header.
        expected: u64,
        /// Checksum of the payload read.
        found: u64,
    },
    /// The payload could not be decoded or encoded.
    #[error("{path}: checkpoint payload: {message}")]
    Codec {
        /// The file.
        path: PathBuf,
        /// Decoder message.
        message: String,
    },
    /// The training-loop state of a checkpoint contradicts itself (a damaged or hand-made
    /// file: the loop never writes such a state).
    #[error("{path}: training state: {field}: {message}")]
    TrainState {
        /// The file.
        path: PathBuf,
        /// The field that disagrees.
        field: &'static str,
        /// What it holds and what was expected.
        message: String,
    },
    /// A checkpoint was resumed with other training settings than those it was written with
    /// (see [`crate::ResumeSettings`]): continuing its state under them would give a training
    /// that neither setting reproduces. Use another checkpoint path, or the same settings.
    #[error(
        "{path}: the checkpoint was written by a training with {field} = {checkpoint}, not {now}: \
         resuming it with other settings would continue another training (use the same settings, \
         or another checkpoint path to start afresh)"
    )]
    ResumeMismatch {
        /// The checkpoint.
        path: PathBuf,
        /// The setting that differs.
        field: &'static str,
        /// Its value in the checkpoint.
        checkpoint: String,
        /// Its value now.
        now: String,
    },
    /// A model would hold more scalars than [`MAX_STORE_ELEMENTS`](crate::MAX_STORE_ELEMENTS)
    /// (a mistyped width, a hand-edited model file): refused before anything is allocated.
    #[error(
        "parameter `{name}` ({rows} × {cols}) would bring the model to {total} scalars; at most {limit} are allowed"
    )]
    TooLarge {
        /// The tensor that does not fit.
        name: String,
        /// Its rows.
        rows: usize,
        /// Its columns.
        cols: usize,
        /// Scalars of the model with it (saturating at `usize::MAX`).
        total: usize,
        /// [`MAX_STORE_ELEMENTS`](crate::MAX_STORE_ELEMENTS).
        limit: usize,
    },
    /// The allocator refused the memory for a parameter (within
    /// [`MAX_STORE_ELEMENTS`](crate::MAX_STORE_ELEMENTS), but more than the machine gives).
    #[error("parameter `{name}`: cannot allocate {bytes} bytes")]
    OutOfMemory {
        /// The tensor.
        name: String,
        /// The bytes asked for.
        bytes: usize,
    },
    /// A stored tensor does not fit the model.
    #[error("{path}: parameter `{name}`: {message}")]
    ParamMismatch {
        /// The file.
        path: PathBuf,
        /// Parameter name.
        name: String,
        /// What differs.
        message: String,
    },
    /// A gradient given to an optimiser does not fit the parameters.
    #[error("gradient of parameter `{name}`: {message}")]
    Gradient {
        /// Parameter name (or `#index` for an id the store does not have).
        name: String,
        /// What does not fit.
        message: String,
    },
    /// Training produced a NaN or infinite loss.
    #[error(
        "non-finite training loss {value} in epoch {} (batch {}, both counted from 1); {}",
        .epoch + 1,
        .batch + 1,
        match .last_good_epoch {
            Some(e) => format!(
                "the parameters are rolled back to the end of epoch {}, the last good one (its \
                 checkpoint, if the training writes one, is kept)",
                e + 1
            ),
            None => "no epoch had finished (a smaller learning rate may help)".to_string(),
        }
    )]
    NonFiniteLoss {
        /// Epoch (0-based).
        epoch: usize,
        /// Mini-batch within the epoch.
        batch: usize,
        /// The loss value.
        value: f64,
        /// The last epoch completed before it (the parameters are rolled back to its end,
        /// which is also the checkpoint on disk when the training writes one), if any.
        last_good_epoch: Option<usize>,
    },
    /// Training produced NaN or infinite gradients from a finite loss.
    #[error(
        "non-finite gradients (global norm {norm}) in epoch {} (batch {}, both counted from 1) \
         although the loss was finite; {}",
        .epoch + 1,
        .batch + 1,
        match .last_good_epoch {
            Some(e) => format!(
                "the parameters are rolled back to the end of epoch {}, the last good one (its \
                 checkpoint, if the training writes one, is kept)",
                e + 1
            ),
            None => "no epoch had finished (a smaller learning rate or gradient clipping \
                     cannot help a NaN: look for an operation with no derivative there)"
                .to_string(),
        }
    )]
    NonFiniteGradient {
        /// Epoch (0-based).
        epoch: usize,
        /// Mini-batch within the epoch.
        batch: usize,
        /// The gradients' global norm (NaN or infinite).
        norm: f64,
        /// As for [`NnError::NonFiniteLoss`].
        last_good_epoch: Option<usize>,
    },
    /// A training configuration value is invalid.
    #[error("invalid training configuration: {field} = {value} ({expected})")]
    Config {
        /// The field.
        field: &'static str,
        /// The value given.
        value: String,
        /// What is expected.
        expected: &'static str,
    },
    /// An error reported by the training task.
    #[error("training task: {0}")]
    Task(String),
}
