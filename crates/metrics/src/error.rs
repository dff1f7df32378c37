//! The crate's error type.

use thiserror::Error;

/// Everything that can go wrong when computing a metric.
///
/// Every variant names the offending input (`field`) and the expected and found values, so that a
/// caller can report the problem without re-deriving it. No function of this crate panics on bad
/// input; they all return one of these.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MetricsError {
    /// A slice does not have the length its declared shape implies.
    #[error("`{field}`: shape {shape} needs {expected} values, found {found}")]
    LengthMismatch {
        /// Name of the input slice.
        field: &'static str,
        /// The declared shape, e.g. `[B=2, H=10, N=12, D=3]`.
        shape: String,
        /// Number of values the shape implies.
        expected: usize,
        /// Number of values supplied.
        found: usize,
    },
    /// A declared dimension is zero where at least one element is required.
    #[error("dimension `{name}` must be at least {min}, found {found}")]
    DimensionTooSmall {
        /// Name of the dimension (`batch`, `horizon`, `nodes`, `dims`, `num_types`, …).
        name: &'static str,
        /// Smallest admissible value.
        min: usize,
        /// Value supplied.
        found: usize,
    },
    /// The product of the declared dimensions does not fit in `usize`.
    #[error("`{field}`: shape {shape} overflows usize")]
    ShapeOverflow {
        /// Name of the input slice.
        field: &'static str,
        /// The declared shape.
        shape: String,
    },
    /// An input holds NaN or ±∞.
    #[error("`{field}`: non-finite value {value} at flat index {index}")]
    NonFinite {
        /// Name of the input slice.
        field: &'static str,
        /// Row-major flat index of the first non-finite value.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// Every node of every sample is masked out, so there is nothing to average.
    #[error("`node_mask` masks out every node of every sample: no value to average")]
    NoValidNodes,
    /// A step index `k` (1-based) is outside `1..=horizon`.
    #[error("step k = {k} is outside 1..={horizon}")]
    StepOutOfRange {
        /// Requested step (1-based).
        k: usize,
        /// Number of predicted steps available.
        horizon: usize,
    },
    /// An edge-type label is not below the declared number of edge types.
    #[error("`{field}`: label {label} at flat index {index} is not below num_types = {num_types}")]
    LabelOutOfRange {
        /// Name of the input slice.
        field: &'static str,
        /// Flat index of the offending label.
        index: usize,
        /// The label found.
        label: usize,
        /// Declared number of edge types K.
        num_types: usize,
    },
    /// A floating-point label (e.g. from a float64 `.npy` adjacency) is not a non-negative integer.
    #[error("`{field}`: value {value} at flat index {index} is not a non-negative integer label")]
    NotALabel {
        /// Name of the input slice.
        field: &'static str,
        /// Flat index of the offending value.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// The permutation search over K! labelings was asked for more edge types than supported.
    #[error("permutation search supports at most {max} edge types, found num_types = {num_types}")]
    TooManyEdgeTypes {
        /// Declared number of edge types K.
        num_types: usize,
        /// Largest supported K.
        max: usize,
    },
    /// A scalar parameter (unit scale, min–max range, travel threshold) is not admissible.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Name of the parameter.
        name: &'static str,
        /// What is wrong, with the values found.
        reason: String,
    },
    /// A curve was asked to be converted to a unit it is already in, or curves in different
    /// units were mixed.
    #[error("unit mismatch: expected {expected:?}, found {found:?}")]
    UnitMismatch {
        /// Unit required by the operation.
        expected: crate::position::ErrorUnit,
        /// Unit of the value supplied.
        found: crate::position::ErrorUnit,
    },
    /// An input does not match what an accumulator (or a set of confusion matrices) was built
    /// for, e.g. a batch with another horizon.
    #[error("{what}: expected {expected}, found {found}")]
    Mismatch {
        /// What differs (`horizon`, `dims`, `num_types`).
        what: &'static str,
        /// Value the accumulator was built for.
        expected: usize,
        /// Value supplied.
        found: usize,
    },
    /// Seed aggregation was given no values.
    #[error("cannot aggregate an empty list of values")]
    EmptyAggregate,
}

/// Shorthand for `Result<T, MetricsError>`.
pub type Result<T> = std::result::Result<T, MetricsError>;

/// Product of `dims`, or [`MetricsError::ShapeOverflow`] naming `field` and `shape`.
pub(crate) fn checked_len(field: &'static str, dims: &[(&str, usize)]) -> Result<usize> {
    dims.iter()
        .try_fold(1usize, |acc, &(_, d)| acc.checked_mul(d))
        .ok_or_else(|| MetricsError::ShapeOverflow {
            field,
            shape: shape_string(dims),
        })
}

/// Formats a shape as `[B=2, H=10, N=12, D=3]`.
pub(crate) fn shape_string(dims: &[(&str, usize)]) -> String {
    let parts: Vec<String> = dims.iter().map(|(n, d)| format!("{n}={d}")).collect();
    format!("[{}]", parts.join(", "))
}

/// Checks that `len` equals the product of `dims`.
pub(crate) fn check_len(field: &'static str, len: usize, dims: &[(&str, usize)]) -> Result<()> {
    let expected = checked_len(field, dims)?;
    if len == expected {
        Ok(())
    } else {
        Err(MetricsError::LengthMismatch {
            field,
            shape: shape_string(dims),
            expected,
            found: len,
        })
    }
}

/// Checks that `value` is at least `min`.
pub(crate) fn check_min(name: &'static str, value: usize, min: usize) -> Result<()> {
    if value >= min {
        Ok(())
    } else {
        Err(MetricsError::DimensionTooSmall {
            name,
            min,
            found: value,
        })
    }
}

/// Checks that every value of `data` is finite.
pub(crate) fn check_finite(field: &'static str, data: &[f32]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(MetricsError::NonFinite {
            field,
            index,
            value: f64::from(data[index]),
        }),
    }
}
