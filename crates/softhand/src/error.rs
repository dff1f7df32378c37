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
    /// Simulating one trajectory failed: which one and with which parameters, the solver's own
    /// error, and the fields that govern the solver.
    #[error("{context}: {error}; {hint}")]
    Simulation {
        /// The trajectory (data set and sample, or trajectory stream, and finger slot) and its
        /// physical parameters.
        context: String,
        /// What the solver reported.
        error: Box<SoftHandError>,
        /// The configuration fields to look at.
        hint: String,
    },
    /// A simulated position is too large for the `f32` values of a data set.
    #[error(
        "frame {frame}: a position coordinate of {value} mm does not fit the f32 of a data set"
    )]
    OutOfRange {
        /// Frame of the position.
        frame: usize,
        /// The coordinate (mm).
        value: f64,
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

impl SoftHandError {
    /// Re-roots the field path of an [`SoftHandError::InvalidParameter`]: a name starting with
    /// `from` gets `to` in place of that prefix (`at("", "suite.")` prefixes every name). Other
    /// errors are returned unchanged.
    pub(crate) fn at(self, from: &str, to: &str) -> Self {
        match self {
            SoftHandError::InvalidParameter {
                name,
                expected,
                found,
            } => {
                let name = match name.strip_prefix(from) {
                    Some(rest) => format!("{to}{rest}"),
                    None => name,
                };
                SoftHandError::InvalidParameter {
                    name,
                    expected,
                    found,
                }
            }
            other => other,
        }
    }
}

/// Shorthand for an [`SoftHandError::InvalidParameter`].
/// A number in scientific notation if its plain form would be long, like `1e300` (`{}` writes 301 digits).
pub(crate) fn num(v: f64) -> String {
    let plain = v.to_string();
    if plain.len() > 16 {
        format!("{v:e}")
    } else {
        plain
    }
}

pub(crate) fn invalid(name: &str, expected: &str, found: impl std::fmt::Display) -> SoftHandError {
    let found = found.to_string();
    // a long plain number (a found f64 of 1e300) in scientific notation, without rounding
    let found = match found.parse::<f64>() {
        Ok(v) if found.len() > 16 => num(v),
        _ => found,
    };
    SoftHandError::InvalidParameter {
        name: name.to_string(),
        expected: expected.to_string(),
        found,
    }
}
