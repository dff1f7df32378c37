//! # smg-autodiff — tape-based reverse-mode automatic differentiation over faer matrices
//!
//! Every model of smg trains on this engine. Values are [`faer::Mat`] matrices laid out
//! *features × items*: each column is one item (a node or an edge of one sample), so the
//! gathers and scatters of message passing move contiguous columns and a linear layer is
//! `W·X + b` with `W` of shape `out × in`.
//!
//! * A [`Tape`] records operations in an arena; a [`Var`] is a cheap `Copy` handle to a value.
//! * [`Tape::backward`] runs one reverse sweep from a scalar loss and **adds** parameter
//!   gradients into a [`Gradients`] store keyed by [`ParamId`].
//! * [`Tape::reset`] keeps every buffer in a pool keyed by shape, so a training loop with fixed
//!   shapes allocates only in its first step.
//! * The tape is generic over the scalar ([`Scalar`]: `f32` for models, `f64` for
//!   [`gradcheck`]), so gradient checks run the very code that trains.
//! * Shape mismatches are **programmer errors** and panic with the op name and both shapes,
//!   like out-of-bounds indexing; user data should be validated before it reaches a tape.
//! * Matrix products use one process-wide [`Parallelism`] setting ([`set_parallelism`]);
//!   the default is sequential, which is deterministic and fastest for NRI-sized products —
//!   parallelise over batch shards (one tape per worker) instead.
//!
//! ## Example: one SGD step of a linear layer
//!
//! ```
//! use faer::Mat;
//! use smg_autodiff::{Gradients, ParamId, Tape};
//!
//! let w = Mat::<f32>::from_fn(2, 3, |i, j| 0.1 * (i + j) as f32); // out × in
//! let b = Mat::<f32>::zeros(2, 1);
//! let x = Mat::<f32>::from_fn(3, 4, |i, j| (i as f32) - (j as f32)); // in × items
//! let target = Mat::<f32>::zeros(2, 4);
//!
//! let mut tape = Tape::new();
//! let mut grads = Gradients::new();
//! let (wv, bv) = (tape.param(ParamId(0), &w), tape.param(ParamId(1), &b));
//! let xv = tape.constant_from(&x);
//! let y = tape.matmul(wv, xv);
//! let y = tape.add_col(y, bv);
//! let t = tape.constant_from(&target);
//! let e = tape.sub(y, t);
//! let e2 = tape.square(e);
//! let loss = tape.mean(e2);
//! tape.backward(loss, &mut grads);
//!
//! let gw = grads.get(ParamId(0)).expect("w reached the loss");
//! assert_eq!((gw.nrows(), gw.ncols()), (2, 3));
//! assert!(tape.scalar(loss) > 0.0);
//! tape.reset(); // ready for the next step, buffers kept
//! ```

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod backward;
mod gradcheck;
mod grads;
mod kernels;
mod lstm;
mod message;
mod norm;
mod scalar;
mod tape;

use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering};

pub use faer;
pub use gradcheck::{
    GradcheckError, GradcheckOptions, GradcheckReport, gradcheck, project_to_scalar, random_mat,
};
pub use grads::{Gradients, ParamId};
pub use message::MessageAct;
pub use norm::BatchNormOut;
pub use scalar::{Scalar, exp_f32, tanh_f32};
pub use tape::{Tape, TapeMemory, Var};

/// How matrix products inside tape operations use threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Parallelism {
    /// One thread per product (the default): deterministic and fastest below ≈ 256³ of work.
    Sequential,
    /// Split each product over this many rayon threads (bit-identical to `Sequential`:
    /// matrix–vector products stay on one thread; `tests/threads.rs`).
    Rayon(NonZeroUsize),
}

/// 0 = sequential, n ≥ 1 = rayon with n threads.
static PARALLELISM: AtomicUsize = AtomicUsize::new(0);

/// Sets the process-wide parallelism of matrix products (ours and faer's decompositions).
pub fn set_parallelism(p: Parallelism) {
    let (v, par) = match p {
        Parallelism::Sequential => (0, faer::Par::Seq),
        Parallelism::Rayon(n) => (n.get(), faer::Par::Rayon(n)),
    };
    PARALLELISM.store(v, Ordering::Relaxed);
    faer::set_global_parallelism(par);
}

/// The current process-wide parallelism of matrix products.
pub fn parallelism() -> Parallelism {
    match NonZeroUsize::new(PARALLELISM.load(Ordering::Relaxed)) {
        None => Parallelism::Sequential,
        Some(n) => Parallelism::Rayon(n),
    }
}

pub(crate) fn par() -> faer::Par {
    match parallelism() {
        Parallelism::Sequential => faer::Par::Seq,
        Parallelism::Rayon(n) => faer::Par::Rayon(n),
    }
}
