//! Errors of smg-baselines.

use std::path::PathBuf;

/// Everything that can go wrong when building, fitting, saving or loading a baseline.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BaselineError {
    /// A configuration value is invalid.
    #[error("invalid baseline configuration: {field} = {value} (expected {expected})")]
    Config {
        /// The field, e.g. `mlp.hidden`.
        field: &'static str,
        /// The value given.
        value: String,
        /// What is expected.
        expected: String,
    },
    /// The training and validation sets (or a set and a model) do not fit together.
    #[error("incompatible data: {what}: expected {expected}, found {found}")]
    Incompatible {
        /// What differs (`nodes`, `units`, …).
        what: &'static str,
        /// Expected value.
        expected: String,
        /// Found value.
        found: String,
    },
    /// No candidate ridge gave a solvable, finite least-squares problem.
    #[error("ridge regression failed for every candidate ridge {ridges:?}: {reason}")]
    Ridge {
        /// The candidates tried.
        ridges: Vec<f64>,
        /// Why the last one failed.
        reason: String,
    },
    /// Reading or writing a saved model failed.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What happened.
        message: String,
    },
    /// A saved model is of another kind than the one loading it.
    #[error("{path}: saved model is a `{found}`, expected a `{expected}`")]
    WrongKind {
        /// The file.
        path: PathBuf,
        /// The kind requested.
        expected: String,
        /// The kind in the file.
        found: String,
    },
    /// An error of smg-data (windows, batches).
    #[error(transparent)]
    Data(#[from] smg_data::DataError),
    /// An error of smg-nn (layers, training loop, checkpoints).
    #[error(transparent)]
    Nn(#[from] smg_nn::NnError),
    /// An error of the forward-model contract.
    #[error(transparent)]
    Model(#[from] smg_data::ModelError),
}

/// `Result` with [`BaselineError`].
pub type Result<T, E = BaselineError> = std::result::Result<T, E>;
