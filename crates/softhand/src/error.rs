//! Error type of the crate.

use thiserror::Error;

/// Everything that can go wrong while building or running a simulation.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SoftHandError {
    /// A parameter is outside its valid range.
    #[error("invalid parameter `{name}`: expected {expected}, found {found}")]
    InvalidParameter {
        /// Name of the parameter (field path).
        name: String,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
    /// The banded Cholesky factorisation met a non-positive pivot.
    #[error("banded Cholesky failed: pivot {pivot} at row {row} is not positive")]
    NotPositiveDefinite {
        /// Row of the failing pivot.
        row: usize,
        /// Value of the failing pivot.
        pivot: f64,
    },
    /// A time step produced a non-finite state.
    #[error("simulation diverged at step {step}: non-finite state")]
    Diverged {
        /// Internal step index at which the state became non-finite.
        step: usize,
    },
    /// A static (Newton) solve did not converge.
    #[error("static solve did not converge after {iterations} iterations (residual {residual})")]
    NoConvergence {
        /// Iterations performed.
        iterations: usize,
        /// Last residual norm.
        residual: f64,
    },
    /// Building a data set failed in the data crate.
    #[error("data set assembly failed: {0}")]
    Data(String),
    /// A configuration file is not what it should be (not JSON, a misspelt or mistyped field).
    #[error("{path}: {message}")]
    BadConfig {
        /// The file.
        path: String,
        /// What is wrong (serde names the field, line and column).
        message: String,
    },
    /// Reading or writing a file failed.
    #[error("i/o error on {path}: {message}")]
    Io {
        /// The file or directory.
        path: String,
        /// The underlying error message.
        message: String,
    },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, SoftHandError>;

/// Shorthand for an [`SoftHandError::InvalidParameter`].
pub(crate) fn invalid(name: &str, expected: &str, found: impl std::fmt::Display) -> SoftHandError {
    SoftHandError::InvalidParameter {
        name: name.to_string(),
        expected: expected.to_string(),
        found: found.to_string(),
    }
}
