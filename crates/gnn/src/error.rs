//! Errors of smg-gnn.

/// Everything that can go wrong in smg-gnn with input a user controls.
/// (Non-exhaustive: later versions may add variants.)
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GnnError {
    /// A configuration value is invalid.
    #[error("invalid NRI configuration: {field} = {value} ({expected})")]
    Config {
        /// The field.
        field: &'static str,
        /// The value given.
        value: String,
        /// What is expected.
        expected: &'static str,
    },
    /// The data do not fit the model or the protocol.
    #[error("{0}")]
    Data(String),
    /// An error of the data crate.
    #[error(transparent)]
    DataSet(#[from] smg_data::DataError),
    /// An error of the layers/training crate (checkpoints, training).
    #[error(transparent)]
    Nn(#[from] smg_nn::NnError),
    /// A forward-model error.
    #[error(transparent)]
    Model(#[from] smg_data::ModelError),
    /// Reading or writing a model file failed.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        message: String,
    },
}
