//! # smg-nn — layers, optimisers, training loop and checkpoints
//!
//! The building blocks of smg's models on top of [`smg_autodiff`]:
//!
//! * a [`ParamStore`] of named tensors (`encoder.mlp1.fc1.weight`) with parameter counts, and
//!   non-trainable buffers (BatchNorm running statistics);
//! * a [`Session`]: the tape of one step, the parameter leaves (each weight goes on the tape
//!   once per step however often it is used), train/eval [`Mode`], the seeded dropout stream,
//!   and queued running-statistics updates;
//! * layers that match their reference definitions: [`Linear`] (PyTorch and Xavier-normal
//!   init), [`Dropout`], [`BatchNorm1d`] (with item masks), NRI's [`MlpBlock`], [`Mlp`],
//!   [`GruCell`] and a stacked [`Lstm`] with PyTorch's equations and gate order;
//! * [`Adam`], [`Sgd`], [`StepLr`], [`clip_grad_norm`];
//! * [`Checkpoint`]s with a checked header, written atomically, and a resumable,
//!   deterministic [`train`] loop with early stopping and best-model selection;
//! * [`gradcheck_params`] for finite-difference checks of any layer's parameter gradients.
//!
//! Layers hold ids, not values, and are generic over the scalar, so the same layer trains in
//! `f32` and is gradient-checked in `f64` (cast the store with [`ParamStore::cast`]).
//!
//! ## Example: an MLP forward pass and its gradients
//!
//! ```
//! use faer::Mat;
//! use rand::SeedableRng;
//! use rand_chacha::ChaCha8Rng;
//! use smg_autodiff::Gradients;
//! use smg_nn::{Activation, Mlp, Mode, ParamStore, Session};
//!
//! let mut rng = ChaCha8Rng::seed_from_u64(0);
//! let mut store = ParamStore::<f32>::new();
//! let mlp = Mlp::new(&mut store, "mlp", &[3, 16, 2], Activation::Relu, false, &mut rng)?;
//! assert_eq!(mlp.num_params(), store.num_params());
//! assert_eq!(store.num_params(), 3 * 16 + 16 + 16 * 2 + 2);
//!
//! let mut s = Session::new();
//! s.begin(Mode::Train, 1);
//! let x = s.tape.constant(Mat::from_fn(3, 5, |i, j| (i + j) as f32 * 0.1)); // features × items
//! let y = mlp.forward(&mut s, &store, x);
//! let loss = s.tape.mean(y);
//! let mut grads = Gradients::new();
//! s.tape.backward(loss, &mut grads);
//! assert!(grads.get(store.id("mlp.0.weight").unwrap()).is_some());
//! # Ok::<(), smg_nn::NnError>(())
//! ```

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod checkpoint;
mod error;
mod gradcheck;
pub mod init;
mod layers;
mod optim;
mod rnn;
mod session;
mod store;
mod train;

pub use checkpoint::{
    Checkpoint, NamedTensor, ResumeSettings, TrainState, architecture_hash, write_atomic,
};
pub use error::NnError;
pub use gradcheck::gradcheck_params;
pub use init::Init;
pub use layers::{Activation, BatchNorm1d, Dropout, Linear, Mlp, MlpBlock};
pub use optim::{Adam, Optimizer, Sgd, StepLr, clip_grad_norm};
pub use rnn::{GruCell, Lstm, LstmState};
pub use session::{Mode, Session};
pub use store::{Kind, MAX_DIM, MAX_STORE_ELEMENTS, ParamStore};
pub use train::{
    EpochEnd, OptimizerConfig, Task, TrainConfig, TrainReport, epoch_order, mix_seed, train,
    train_sharded,
};
