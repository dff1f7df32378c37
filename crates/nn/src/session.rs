//! A forward/backward session: the tape, the parameter leaves of this step, the mode, the
//! dropout random stream and pending updates of running statistics.

use faer::Mat;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use smg_autodiff::{ParamId, Scalar, Tape, Var};

use crate::store::ParamStore;

/// Training or evaluation behaviour of Dropout and BatchNorm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Dropout active, BatchNorm uses and updates batch statistics.
    Train,
    /// Dropout is the identity, BatchNorm uses its running statistics.
    Eval,
}

/// Everything one step of a model needs besides the parameters: reuse it across steps
/// ([`Session::begin`] resets it and keeps every buffer).
///
/// Layers take `(&mut Session, &ParamStore)`: the store is only read, so several sessions (one
/// per batch shard and thread) can run on one store. Running-statistics updates are queued and
/// applied with [`Session::apply_updates`].
#[derive(Debug)]
pub struct Session<T: Scalar = f32> {
    /// The tape of this step.
    pub tape: Tape<T>,
    leaves: Vec<Option<Var>>,
    mode: Mode,
    rng: ChaCha8Rng,
    updates: Vec<(ParamId, Mat<T>)>,
}

impl<T: Scalar> Default for Session<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Scalar> Session<T> {
    /// A session in training mode with dropout seed 0.
    pub fn new() -> Self {
        Self {
            tape: Tape::new(),
            leaves: Vec::new(),
            mode: Mode::Train,
            rng: ChaCha8Rng::seed_from_u64(0),
            updates: Vec::new(),
        }
    }

    /// Starts a step: clears the tape (keeping its buffers), sets the mode and reseeds the
    /// dropout stream. Gradient recording is on in training mode and off in evaluation mode.
    pub fn begin(&mut self, mode: Mode, seed: u64) {
        self.tape.reset();
        self.tape.set_recording(mode == Mode::Train);
        self.leaves.clear();
        self.mode = mode;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.updates.clear();
    }

    /// Like [`Session::begin`] but keeps gradient recording on in evaluation mode (for gradient
    /// checks of eval-mode behaviour).
    pub fn begin_recording(&mut self, mode: Mode, seed: u64) {
        self.begin(mode, seed);
        self.tape.set_recording(true);
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// `true` in training mode.
    pub fn training(&self) -> bool {
        self.mode == Mode::Train
    }

    /// The dropout random stream of this step.
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    /// The tape leaf of parameter `id`, put on the tape once per step (an RNN reusing a weight
    /// at every time step does not copy it again).
    pub fn param(&mut self, store: &ParamStore<T>, id: ParamId) -> Var {
        let i = id.index();
        if self.leaves.len() <= i {
            self.leaves.resize(i + 1, None);
        }
        if let Some(v) = self.leaves[i] {
            return v;
        }
        let v = self.tape.param(id, store.value(id));
        self.leaves[i] = Some(v);
        v
    }

    /// Queues a new value for a buffer (BatchNorm running statistics).
    pub fn queue_update(&mut self, id: ParamId, value: Mat<T>) {
        self.updates.push((id, value));
    }

    /// Writes queued buffer updates into the store, in the order they were queued.
    pub fn apply_updates(&mut self, store: &mut ParamStore<T>) {
        for (id, v) in self.updates.drain(..) {
            *store.value_mut(id) = v;
        }
    }

    /// Removes and returns the queued buffer updates (for combining several sessions' updates).
    pub fn take_updates(&mut self) -> Vec<(ParamId, Mat<T>)> {
        std::mem::take(&mut self.updates)
    }

    /// Number of queued buffer updates.
    pub fn pending_updates(&self) -> usize {
        self.updates.len()
    }
}

impl<T: Scalar> Session<T> {
    /// An inverted-dropout mask constant of shape `r × c`: each entry is `0` with probability
    /// `p` and `1/(1−p)` otherwise, drawn from this step's stream.
    pub fn dropout_mask(&mut self, r: usize, c: usize, p: f64) -> Var {
        let keep = T::from_f64(1.0 / (1.0 - p));
        self.random_constant(r, c, |u| if u < p { T::ZERO } else { keep })
    }

    /// A constant of shape `r × c` whose entries are `f(u)` for uniforms `u ∈ [0, 1)` (53 random
    /// bits each) drawn from this step's stream in column-major order — e.g. Gumbel noise.
    pub fn random_constant(&mut self, r: usize, c: usize, f: impl Fn(f64) -> T) -> Var {
        use rand::Rng;
        let rng = &mut self.rng;
        self.tape.constant_fn(r, c, |_, _| {
            let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
            f(u)
        })
    }
}
