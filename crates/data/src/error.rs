//! The error type of `smg-data`.

use std::path::PathBuf;

/// Everything that can go wrong when building, validating, transforming, loading or saving a
/// data set. Every variant names the offending field, sample, frame, node or file, and the
/// expected and found values where there are any.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A dimension that must be positive is zero.
    #[error("dimension `{field}` must be at least 1, found 0")]
    ZeroDimension {
        /// Name of the dimension (`frames`, `nodes`, `state_dims`, …).
        field: &'static str,
    },
    /// A flat buffer does not have the length its shape requires.
    #[error("field `{field}` has {found} values, expected {expected} ({shape})")]
    LengthMismatch {
        /// Name of the buffer (`state`, `actions`, `edges`, `mask`, `meta`, …).
        field: &'static str,
        /// The length implied by the shape.
        expected: usize,
        /// The length supplied.
        found: usize,
        /// The shape, spelled out, e.g. `[S=2, T=10, N=5, Ds=4]`.
        shape: String,
    },
    /// The state quantities do not add up to the state dimension.
    #[error(
        "state quantities {quantities} cover {found} dimensions, expected state_dims = {expected}"
    )]
    QuantityDims {
        /// The quantities, spelled out.
        quantities: String,
        /// `state_dims` of the data set.
        expected: usize,
        /// Sum of the quantities' dimensions.
        found: usize,
    },
    /// A state or action value is NaN or infinite.
    #[error("non-finite {field} value {value} at sample {sample}, frame {frame}{node_text}, dim {dim}",
        node_text = node.map(|n| format!(", node {n}")).unwrap_or_default())]
    NonFinite {
        /// `state` or `actions`.
        field: &'static str,
        /// Sample index.
        sample: usize,
        /// Frame index.
        frame: usize,
        /// Node index (`None` for actions, which are per hand, not per node).
        node: Option<usize>,
        /// Feature dimension.
        dim: usize,
        /// The offending value.
        value: f32,
    },
    /// A state value of an absent node (mask `false`) that is not 0: absent nodes hold zeros,
    /// which models, metrics and normalisation rely on.
    #[error(
        "state value {value} at sample {sample}, frame {frame}, node {node}, dim {dim}: the node \
         is absent (mask false), and absent nodes must hold 0 (mark it present, or zero it)"
    )]
    AbsentNodeValue {
        /// Sample index.
        sample: usize,
        /// Frame index.
        frame: usize,
        /// Node index.
        node: usize,
        /// Feature dimension.
        dim: usize,
        /// The offending value.
        value: f32,
    },
    /// An edge from a node to itself.
    #[error(
        "edges[{sample}][{node}][{node}] = {value}: self-loops are not allowed (diagonal must be 0)"
    )]
    EdgeDiagonal {
        /// Sample index.
        sample: usize,
        /// Node index.
        node: usize,
        /// The non-zero edge type found on the diagonal.
        value: u8,
    },
    /// An edge touches a node that the mask marks as absent.
    #[error(
        "edges[{sample}][{row}][{col}] = {value} touches node {absent}, which is absent in sample {sample}'s mask"
    )]
    EdgeTouchesAbsentNode {
        /// Sample index.
        sample: usize,
        /// Row of the edge matrix (the receiver in NRI's convention).
        row: usize,
        /// Column of the edge matrix (the sender in NRI's convention).
        col: usize,
        /// The edge type.
        value: u8,
        /// The absent node (`row` or `col`).
        absent: usize,
    },
    /// The attached normalisation does not fit the data set.
    #[error("normalisation does not match the data set: {reason}")]
    NormalisationMismatch {
        /// What differs.
        reason: String,
    },
    /// A normalisation range has zero or negative width, or is not finite.
    #[error(
        "cannot normalise quantity `{quantity}`: fitted range [{min}, {max}] is empty or not finite"
    )]
    DegenerateRange {
        /// Quantity name (`actions` for the actions).
        quantity: String,
        /// Fitted minimum.
        min: f64,
        /// Fitted maximum.
        max: f64,
    },
    /// No present value to fit a normalisation on.
    #[error("cannot fit a normalisation on `{quantity}`: no present values")]
    NothingToFit {
        /// Quantity name.
        quantity: String,
    },
    /// The data set is in the wrong units for the requested operation.
    #[error("data set is in {found} units, expected {expected} units")]
    WrongUnits {
        /// The units the operation needs.
        expected: &'static str,
        /// The units the data set is in.
        found: &'static str,
    },
    /// The operation needs a normalisation but none is attached.
    #[error("the data set has no attached normalisation (fit one on the training set first)")]
    NoNormalisation,
    /// An index (sample, node, frame) is out of range.
    #[error("{field} index {index} is out of range (the data set has {len})")]
    IndexOutOfRange {
        /// What kind of index.
        field: &'static str,
        /// The index given.
        index: usize,
        /// The number of valid indices.
        len: usize,
    },
    /// A window or window specification does not fit.
    #[error("invalid window: {reason}")]
    InvalidWindow {
        /// What is wrong.
        reason: String,
    },
    /// An invalid argument (batch size 0, negative noise, bad permutation, …).
    #[error("invalid argument `{field}`: expected {expected}, found {found}")]
    InvalidArgument {
        /// Argument name.
        field: &'static str,
        /// What was expected.
        expected: String,
        /// What was found.
        found: String,
    },
    /// Two data sets cannot be combined.
    #[error("incompatible data sets: {reason}")]
    Incompatible {
        /// What differs.
        reason: String,
    },
    /// An I/O error on a file.
    #[error("{action} {path}: {cause}")]
    Io {
        /// What was being done (`reading`, `writing`, `renaming`, …).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error (part of the message, so not repeated as a source).
        cause: std::io::Error,
    },
    /// A native file does not start with the `.smg` magic bytes.
    #[error("{path}: not an smg data set file (magic bytes {found:?}, expected {expected:?})")]
    BadMagic {
        /// The file.
        path: PathBuf,
        /// The bytes found.
        found: Vec<u8>,
        /// The magic bytes expected.
        expected: Vec<u8>,
    },
    /// A native file has a format version this build cannot read.
    #[error(
        "{path}: unsupported data set file version {found} (this build reads version {supported})"
    )]
    UnsupportedVersion {
        /// The file.
        path: PathBuf,
        /// The version in the file.
        found: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// A file ends early.
    #[error("{path}: file is truncated: {what} needs {expected} bytes, only {found} present")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Which part is cut short (`header`, `payload`).
        what: &'static str,
        /// Bytes needed.
        expected: u64,
        /// Bytes present.
        found: u64,
    },
    /// A file has bytes after its payload.
    #[error("{path}: {found} unexpected trailing bytes after the payload")]
    TrailingBytes {
        /// The file.
        path: PathBuf,
        /// Number of extra bytes.
        found: u64,
    },
    /// The payload checksum does not match the header.
    #[error(
        "{path}: file is corrupted: payload checksum {found:#018x}, header says {expected:#018x}"
    )]
    ChecksumMismatch {
        /// The file.
        path: PathBuf,
        /// Checksum stored in the header.
        expected: u64,
        /// Checksum of the payload read.
        found: u64,
    },
    /// The payload could not be decoded or encoded.
    #[error("{path}: cannot {action} payload: {message}")]
    Codec {
        /// The file.
        path: PathBuf,
        /// `encode` or `decode`.
        action: &'static str,
        /// The codec's message.
        message: String,
    },
    /// The header and the decoded payload disagree.
    #[error("{path}: header says {field} = {header}, payload has {payload}")]
    HeaderMismatch {
        /// The file.
        path: PathBuf,
        /// The field.
        field: &'static str,
        /// Value in the header.
        header: u64,
        /// Value in the payload.
        payload: u64,
    },
    /// A loaded file holds an invalid data set.
    #[error("{path}: {cause}")]
    InvalidFile {
        /// The file.
        path: PathBuf,
        /// The validation error (part of the message, so not repeated as a source).
        cause: Box<DataError>,
    },
    /// A `.npy` file cannot be parsed or written.
    #[error("{path}: {message}")]
    Npy {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A `.npy` file has an unsupported element type.
    #[error("{path}: unsupported dtype {found}, expected {expected}")]
    NpyDtype {
        /// The file.
        path: PathBuf,
        /// What the file has.
        found: String,
        /// What is supported.
        expected: &'static str,
    },
    /// A `.npy` file has the wrong shape.
    #[error("{path}: shape {found:?}, expected {expected}")]
    NpyShape {
        /// The file.
        path: PathBuf,
        /// The shape found.
        found: Vec<u64>,
        /// The shape expected, spelled out.
        expected: String,
    },
    /// `vel` was declared to hold actions, but they differ between present nodes.
    #[error(
        "{path}: vel is declared to hold actions (the same on every node), but sample {sample}, frame {frame}, dim {dim} is {found} on node {node} and {expected} on node {first_node}"
    )]
    ActionsDifferAcrossNodes {
        /// The file.
        path: PathBuf,
        /// Sample index.
        sample: usize,
        /// Frame index.
        frame: usize,
        /// Action dimension.
        dim: usize,
        /// The first present node, whose value is taken as the action.
        first_node: usize,
        /// The node whose value differs.
        node: usize,
        /// Value on `first_node`.
        expected: f64,
        /// Value on `node`.
        found: f64,
    },
    /// An edge value in a `.npy` file is not a small non-negative integer.
    #[error(
        "{path}: edges[{sample}][{row}][{col}] = {value} is not an integer edge type in 0..=255"
    )]
    BadEdgeValue {
        /// The file.
        path: PathBuf,
        /// Sample index.
        sample: usize,
        /// Row.
        row: usize,
        /// Column.
        col: usize,
        /// The value found.
        value: f64,
    },
}

/// Shorthand for `Result<T, DataError>`.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
