//! The error type of the experiment suite.

use std::path::PathBuf;

/// Everything that can go wrong while planning, running or reporting experiments.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExpError {
    /// A profile file could not be read or parsed.
    #[error("profile {path}: {message}")]
    Profile {
        /// The profile file.
        path: PathBuf,
        /// What is wrong (the TOML parser names the line and field).
        message: String,
    },
    /// A setting has an invalid value.
    #[error("invalid setting `{field}`: expected {expected}, found {found}")]
    Config {
        /// Dotted name of the setting (`protocol.context`).
        field: String,
        /// What is accepted.
        expected: String,
        /// What was given.
        found: String,
    },
    /// A model family is not part of this build.
    #[error("model `{model}` is not available in this build: {reason}")]
    Unavailable {
        /// Model name.
        model: String,
        /// Why.
        reason: String,
    },
    /// A data-set operation failed.
    #[error("data: {0}")]
    Data(#[from] smg_data::DataError),
    /// A metric could not be computed.
    #[error("metrics: {0}")]
    Metrics(#[from] smg_metrics::MetricsError),
    /// A model failed to predict.
    #[error("model: {0}")]
    Model(#[from] smg_data::ModelError),
    /// The simulator failed.
    #[error("simulator: {0}")]
    Simulator(String),
    /// Training a model failed.
    #[error("training {model}: {message}")]
    Training {
        /// Model label.
        model: String,
        /// What happened.
        message: String,
    },
    /// A file could not be read or written.
    #[error("cannot {action} {path}: {message}")]
    Io {
        /// `read`, `write`, `create directory`, …
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The cause.
        message: String,
    },
    /// A data set file that cannot be used as asked (e.g. a validation set in other units
    /// than the training set's normalisation), naming the file.
    #[error("{path}: {source}")]
    DataFile {
        /// The file.
        path: PathBuf,
        /// Why.
        source: smg_data::DataError,
    },
    /// A stored file does not hold what it should.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// `--report-only` found no data of this configuration: nothing of it has run yet.
    #[error(
        "{path}: no data of this profile and code version here, so no cell of it has run \
         (run the experiments without --report-only first, or check --out and the checkout)"
    )]
    NoData {
        /// The missing data file.
        path: PathBuf,
    },
    /// Another process works in the same directory (a suite run in `<out>/<profile>`, a
    /// training in `smg train --out`): it holds the directory's lock file
    /// ([`crate::store::DirLock`]).
    #[error(
        "{dir} is in use by another run ({holder}; lock file {lock}): wait for it to finish or \
         stop it{hint}"
    )]
    Busy {
        /// The directory.
        dir: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// Who holds it, as far as the lock file says (`process 1234 on host`).
        holder: String,
        /// What the caller may do meanwhile (empty, or starting with `; `).
        hint: &'static str,
    },
    /// A figure could not be drawn.
    #[error("figure {path}: {message}")]
    Plot {
        /// The SVG file.
        path: PathBuf,
        /// The plotting error.
        message: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = ExpError> = std::result::Result<T, E>;

impl ExpError {
    /// An [`ExpError::Io`] from an I/O error.
    pub fn io(action: &'static str, path: impl Into<PathBuf>, e: impl std::fmt::Display) -> Self {
        ExpError::Io {
            action,
            path: path.into(),
            message: e.to_string(),
        }
    }

    /// An [`ExpError::Config`].
    pub fn config(
        field: impl Into<String>,
        expected: impl Into<String>,
        found: impl std::fmt::Display,
    ) -> Self {
        ExpError::Config {
            field: field.into(),
            expected: expected.into(),
            found: found.to_string(),
        }
    }
}
