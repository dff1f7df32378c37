//! # smg-data — trajectory data sets for the Sensorimotor Graph
//!
//! The one data model every smg model, metric and tool reads:
//!
//! - [`Dataset`]: S samples × T frames × N nodes of **state** `[S, T, N, Ds]` (what models
//!   predict), optional **actions** `[S, T, F]` (known commands; the action of frame t drives the
//!   step t → t+1), optional ground-truth **edges** `[S, N, N]` (small integer edge types), a
//!   **node mask** `[S, N]` and typed per-sample [`SampleMeta`]. Validated on construction and
//!   on load, with typed [`DataError`]s naming sample, frame and node.
//! - [`Normalisation`]: min–max to [−1, 1], fitted on the training set only, one scalar per
//!   state [`Quantity`] and one for the actions; stored with the data set.
//!
//! ```
//! use smg_data::{Dataset, DatasetParts, Dims, Quantity};
//!
//! // 1 sample, 3 frames, 2 nodes with 1-D positions, 1 action.
//! let dims = Dims { samples: 1, frames: 3, nodes: 2, state_dims: 1, action_dims: 1 };
//! let mut ds = Dataset::from_parts(DatasetParts {
//!     dims,
//!     quantities: vec![Quantity::new("position", 1, "mm")],
//!     state: vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0],
//!     actions: vec![0.5, 0.5, 0.0],
//!     edges: Some(vec![0, 1, 1, 0]),
//!     ..DatasetParts::default()
//! })?;
//! assert_eq!(ds.state_at(0, 1, 1), &[11.0]);
//! let norm = ds.fit_normalisation()?.clone();
//! assert_eq!(norm.state[0].range.min, 0.0);
//! // An MSE of 0.01 in normalised units is 0.01 · 6² = 0.36 mm².
//! assert!((0.01 * norm.squared_error_factor(0).unwrap() - 0.36).abs() < 1e-12);
//! # Ok::<(), smg_data::DataError>(())
//! ```
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod dataset;
pub mod error;
pub mod model;
pub mod native;
pub mod normalise;
pub mod npy;
pub mod rng;
pub mod springs;
pub mod transform;
pub mod window;

pub use dataset::{Dataset, DatasetParts, Dims, Quantity, SampleMeta, Units};
pub use error::{DataError, Result};
pub use model::{
    ActionShape, ActionTensor, ForecastBatch, ForecastInput, ForwardModel, FrameBlock, HoldLast,
    ModelError, StateShape, StateTensor,
};
pub use normalise::{MinMax, Normalisation, QuantityRange};
pub use npy::{
    NpyExport, NpyFloat, NpyImport, NpyPaths, VelExport, VelMeaning, export_npy, import_npy,
};
pub use springs::{SpringsConfig, SpringsSplit, generate_springs};
pub use transform::{finger_nodes, node_permutation, sequential_batches, shuffled_batches};
pub use window::{ForecastWindow, FrameRange, WindowSpec};
