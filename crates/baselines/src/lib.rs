//! # smg-baselines — LINEAR, MLP and LSTM forward models
//!
//! The non-structured baselines of the Sensorimotor Graph thesis (§5.2), each a
//! [`smg_data::ForwardModel`] that rolls out on its own predictions, driven at predicted step h
//! by `step_actions[h]` exactly as the contract in [`smg_data::model`] prescribes
//! (full description, parameter counts and training: `docs/baselines.md`):
//!
//! - [`LinearModel`] — `s_{t+1} = W·[s_{t−4…t}, a_{t−5…t}] + b` over all nodes, fitted in closed
//!   form by ridge least squares (Cholesky of the normal equations in f64), the ridge chosen by
//!   the validation roll-out error, optionally refined through the roll-out;
//! - [`MlpModel`] — the same input through two ReLU layers of 256, trained through the
//!   multi-step roll-out with the Gaussian NLL (σ² = 5e−5) or the MSE;
//! - [`LstmModel`] — per node with shared parameters: MLP in (256, ReLU), a 2-layer LSTM (256),
//!   MLP out, residual; actions appended to each node's input; a 50-frame burn-in initialises
//!   the state; NRI's "joint" variant on request.
//!
//! [`Baseline`] / [`BaselineConfig`] hold any of the three (fit, save, load by kind).
//!
//! Training goes through smg-nn's loop ([`smg_nn::train`]): checkpoints, exact resume, early
//! stopping and best-epoch selection on the validation roll-out MSE. Absent (masked) nodes are
//! zero in every input and excluded from every loss. Everything is seeded and deterministic.
//!
//! ## Example: LINEAR on an action-driven system
//!
//! ```
//! use smg_baselines::{FitOptions, FlatInput, LinearConfig, LinearModel, Windows};
//! use smg_data::{Dataset, DatasetParts, Dims, ForwardModel, WindowSpec};
//!
//! // 4 samples of 30 frames, 1 node with a 1-D state: x_{t+1} = 0.9·x_t + a_t.
//! let (samples, frames) = (4, 30);
//! let mut state = Vec::new();
//! let mut actions = Vec::new();
//! for s in 0..samples {
//!     let mut x = 0.1 * s as f32;
//!     for t in 0..frames {
//!         let a = (0.7 * t as f32 + s as f32).sin() * 0.1;
//!         state.push(x);
//!         actions.push(a);
//!         x = 0.9 * x + a;
//!     }
//! }
//! let dims = Dims { samples, frames, nodes: 1, state_dims: 1, action_dims: 1 };
//! let data = Dataset::from_parts(DatasetParts { dims, state, actions, ..Default::default() })?;
//!
//! let cfg = LinearConfig {
//!     input: FlatInput { state_frames: 1, action_frames: 1, residual: false },
//!     selection: Windows { horizon: 5, stride: 5, ..Windows::default() },
//!     ..LinearConfig::default()
//! };
//! let fitted = LinearModel::fit(&data, &data, &cfg, &FitOptions::default())?;
//! let w = fitted.model.weight();
//! assert!((w[(0, 0)] - 0.9).abs() < 1e-4 && (w[(0, 1)] - 1.0).abs() < 1e-4);
//!
//! // Roll out 10 steps after 3 context frames.
//! let spec = WindowSpec::new(3, 10);
//! let batch = data.forecast_batch(&spec, &spec.windows(&data)?)?;
//! let pred = fitted.model.predict(&batch.input)?;
//! let err = pred.data.iter().zip(&batch.target.data).map(|(p, t)| (p - t).abs()).fold(0.0, f32::max);
//! assert!(err < 1e-4);
//! assert_eq!(fitted.model.num_params(), 3); // W (1 × 2) and b
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod any;
mod common;
mod error;
mod flat;
mod linear;
mod lstm;
mod mlp;

pub use any::{Baseline, BaselineConfig};
pub use common::{
    FitOptions, FitReport, Loss, MODEL_FILE, ModelDims, RidgeCandidate, RidgeReport, SAVE_FORMAT,
    TrainSettings, Trained, WEIGHTS_FILE, Windows,
};
pub use error::{BaselineError, Result};
pub use flat::FlatInput;
pub use linear::{LinearConfig, LinearModel};
pub use lstm::{LstmConfig, LstmModel, LstmVariant, MAX_LSTM_LAYERS};
pub use mlp::{MAX_MLP_LAYERS, MlpConfig, MlpModel};
