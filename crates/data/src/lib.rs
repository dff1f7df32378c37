//! # smg-data — trajectory data sets for the Sensorimotor Graph
//!
//! The one data model every smg model, metric and tool reads (full description with file
//! layouts: `docs/datasets.md`):
//!
//! - [`Dataset`]: S samples × T frames × N nodes of **state** `[S, T, N, Ds]` (what models
//!   predict), optional **actions** `[S, T, F]` (known commands; the action of frame t drives the
//!   step t → t+1), optional ground-truth **edges** `[S, N, N]` (small integer edge types, NRI
//!   convention `edges[s][i][j]`: receiver i, sender j), a **node mask** `[S, N]` and typed
//!   per-sample [`SampleMeta`]. Validated on construction and on load, with typed
//!   [`DataError`]s naming sample, frame and node.
//! - [`Normalisation`]: min–max to [−1, 1], fitted on the training set only, one scalar per
//!   state [`Quantity`] and one for the actions; stored with the data set;
//!   [`MinMax::squared_error_factor`] converts normalised squared errors to mm².
//! - [`WindowSpec`] / [`ForecastWindow`]: context (burn-in) + horizon windows shared by every
//!   model, and the [`ForwardModel`] contract with its [`ForecastInput`] /
//!   [`StateTensor`] types (see [`model`] for the exact frame/action alignment).
//! - Seeded transformations ([`transform`]): node permutation, finger masking/padding,
//!   observation noise, mini-batches; all randomness from [`rng::rng_for`]`(seed, purpose,
//!   index)`.
//! - Files: the native `.smg` format ([`native`]; header, checksum, atomic write) and NRI/SMG
//!   `.npy` import/export ([`npy`]).
//! - The NRI springs benchmark generator ([`springs`]), parallel and bit-identical for any
//!   thread count.
//!
//! ```
//! use smg_data::{Dataset, DatasetParts, Dims, ForwardModel, HoldLast, Quantity, WindowSpec};
//!
//! // 1 sample, 6 frames, 2 nodes with 1-D positions, 1 action per frame.
//! let dims = Dims { samples: 1, frames: 6, nodes: 2, state_dims: 1, action_dims: 1 };
//! let mut ds = Dataset::from_parts(DatasetParts {
//!     dims,
//!     quantities: vec![Quantity::new("position", 1, "mm")],
//!     state: vec![0.0, 10.0, 1.0, 11.0, 2.0, 12.0, 3.0, 13.0, 4.0, 14.0, 5.0, 15.0],
//!     actions: vec![0.5, 0.5, 0.0, 1.0, 1.0, 0.0],
//!     edges: Some(vec![0, 1, 1, 0]),
//!     ..DatasetParts::default()
//! })?;
//! assert_eq!(ds.state_at(0, 1, 1), &[11.0]);
//!
//! // Fit the normalisation on the training set and work in normalised units.
//! let norm = ds.fit_normalisation()?.clone();
//! assert_eq!((norm.state[0].range.min, norm.state[0].range.max), (0.0, 15.0));
//! let train = ds.to_normalised()?;
//!
//! // Windows: 3 context frames, then predict 2; one window per sample at frame 0.
//! let spec = WindowSpec::new(3, 2);
//! let batch = train.forecast_batch(&spec, &spec.windows(&train)?)?;
//! // step_actions[h] is the action of the frame before predicted frame h: frames 2 and 3.
//! assert_eq!(batch.input.step_actions.data, vec![train.action_at(0, 2)[0], train.action_at(0, 3)[0]]);
//!
//! // Any ForwardModel predicts [B, H, N, Ds]; HoldLast repeats the last context frame.
//! let pred = HoldLast.predict(&batch.input)?;
//! batch.input.check_prediction(HoldLast.name(), &pred)?;
//! let mse: f64 = pred.data.iter().zip(&batch.target.data)
//!     .map(|(p, t)| f64::from(p - t).powi(2)).sum::<f64>() / pred.data.len() as f64;
//! // The same error in mm²: multiply by ((max − min) / 2)².
//! let mse_mm2 = mse * norm.squared_error_factor(0).unwrap();
//! assert!((mse_mm2 - 2.5).abs() < 1e-4); // errors of 1 and 2 mm on both nodes
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod dataset;
pub mod error;
pub mod memory;
pub mod model;
pub mod native;
pub mod normalise;
pub mod npy;
pub mod rng;
pub mod springs;
pub mod transform;
pub mod window;

pub use dataset::{Dataset, DatasetParts, Dims, Quantity, SampleMeta, Units, describe_quantities};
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
