//! Optimisers (Adam, SGD), the step learning-rate schedule and gradient clipping.

use faer::Mat;
use serde::{Deserialize, Serialize};
use smg_autodiff::{Gradients, ParamId};

use crate::error::NnError;
use crate::store::{Kind, ParamStore};

/// Adam (Kingma & Ba) with PyTorch's update and L2 weight decay:
///
/// ```text
/// g ← g + λ·p;  m ← β₁m + (1−β₁)g;  v ← β₂v + (1−β₂)g²
/// p ← p − (lr / (1−β₁ᵗ)) · m / (√v / √(1−β₂ᵗ) + ε)
/// ```
///
/// `t` counts the optimiser's steps, one for every parameter; PyTorch counts per parameter
/// the steps in which it had a gradient. The two agree when every parameter gets a gradient in
/// every step (every model of this workspace: a parameter without one in a step is skipped and
/// keeps its moments); a parameter that first gets a gradient after many steps takes smaller,
/// less bias-corrected first steps here than in PyTorch.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    /// β₁ (0.9).
    pub beta1: f64,
    /// β₂ (0.999).
    pub beta2: f64,
    /// ε (1e-8).
    pub eps: f64,
    /// L2 weight decay λ (0).
    pub weight_decay: f64,
    /// Steps taken.
    pub t: u64,
    /// First moments per parameter id (column-major), empty until first used.
    m: Vec<Vec<f32>>,
    /// Second moments per parameter id.
    v: Vec<Vec<f32>>,
}

impl Adam {
    /// Adam with PyTorch's defaults and the given learning rate.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            t: 0,
            m: Vec::new(),
            v: Vec::new(),
        }
    }

    /// Sets the weight decay.
    pub fn with_weight_decay(mut self, wd: f64) -> Self {
        self.weight_decay = wd;
        self
    }

    fn step(&mut self, store: &mut ParamStore<f32>, grads: &Gradients<f32>) {
        // Saturating: a step count read from a (hand-made) checkpoint near u64::MAX overflowed
        // (a panic with overflow checks, t = 0 and an infinite step without), and `as i32`
        // turned counts ≥ 2³¹ negative. Past 2³¹ steps β^t is 0 in f64, the limit anyway.
        self.t = self.t.saturating_add(1);
        let t = i32::try_from(self.t).unwrap_or(i32::MAX);
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let step = (self.lr / bc1) as f32;
        let sqrt_bc2 = bc2.sqrt() as f32;
        let (eps, wd) = (self.eps as f32, self.weight_decay as f32);
        for (id, g) in grads.iter() {
            if id.index() >= store.len() || store.kind(id) != Kind::Param {
                continue;
            }
            let i = id.index();
            // The moments are checked together: they come from a checkpoint as two separate
            // lists, which a damaged or hand-made file may give different lengths.
            for s in [&mut self.m, &mut self.v] {
                if s.len() <= i {
                    s.resize_with(i + 1, Vec::new);
                }
            }
            let p = store.value_mut(id);
            let (r, c) = (p.nrows(), p.ncols());
            if self.m[i].len() != r * c || self.v[i].len() != r * c {
                self.m[i] = vec![0.0; r * c];
                self.v[i] = vec![0.0; r * c];
            }
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            for j in 0..c {
                let pj = p.col_as_slice_mut(j);
                let gj = g.col_as_slice(j);
                let mj = &mut m[j * r..(j + 1) * r];
                let vj = &mut v[j * r..(j + 1) * r];
                for (((p, &g), m), v) in pj.iter_mut().zip(gj).zip(mj).zip(vj) {
                    let g = g + wd * *p;
                    *m = b1 * *m + (1.0 - b1) * g;
                    *v = b2 * *v + (1.0 - b2) * g * g;
                    let denom = v.sqrt() / sqrt_bc2 + eps;
                    *p -= step * *m / denom;
                }
            }
        }
    }
}

/// Plain stochastic gradient descent with optional momentum and L2 weight decay (PyTorch's
/// formulation: `b ← μb + g`, `p ← p − lr·b`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Sgd {
    /// Learning rate.
    pub lr: f64,
    /// Momentum μ (0 = none).
    pub momentum: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
    buf: Vec<Vec<f32>>,
}

impl Sgd {
    /// SGD without momentum.
    pub fn new(lr: f64) -> Self {
        Self {
            lr,
            momentum: 0.0,
            weight_decay: 0.0,
            buf: Vec::new(),
        }
    }

    fn step(&mut self, store: &mut ParamStore<f32>, grads: &Gradients<f32>) {
        let (lr, mu, wd) = (
            self.lr as f32,
            self.momentum as f32,
            self.weight_decay as f32,
        );
        for (id, g) in grads.iter() {
            if id.index() >= store.len() || store.kind(id) != Kind::Param {
                continue;
            }
            let i = id.index();
            let p = store.value_mut(id);
            let (r, c) = (p.nrows(), p.ncols());
            if mu != 0.0 {
                if self.buf.len() <= i {
                    self.buf.resize_with(i + 1, Vec::new);
                }
                if self.buf[i].len() != r * c {
                    self.buf[i] = vec![0.0; r * c];
                }
            }
            for j in 0..c {
                let pj = p.col_as_slice_mut(j);
                let gj = g.col_as_slice(j);
                if mu != 0.0 {
                    let bj = &mut self.buf[i][j * r..(j + 1) * r];
                    for ((p, &g), b) in pj.iter_mut().zip(gj).zip(bj) {
                        *b = mu * *b + g + wd * *p;
                        *p -= lr * *b;
                    }
                } else {
                    for (p, &g) in pj.iter_mut().zip(gj) {
                        *p -= lr * (g + wd * *p);
                    }
                }
            }
        }
    }
}

/// An optimiser with serialisable state (saved in checkpoints).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub enum Optimizer {
    /// Adam.
    Adam(Adam),
    /// SGD.
    Sgd(Sgd),
}

impl Optimizer {
    /// Applies one update from `grads` to the trainable parameters of `store` (buffers are
    /// never touched).
    ///
    /// # Errors
    /// [`NnError::Gradient`], before anything is updated, for a gradient of an id `store`
    /// does not have, or of another shape than its parameter (it was truncated, skipped or
    /// panicked in faer).
    pub fn step(
        &mut self,
        store: &mut ParamStore<f32>,
        grads: &Gradients<f32>,
    ) -> Result<(), NnError> {
        check_gradients(store, grads)?;
        self.validate()?;
        match self {
            Optimizer::Adam(a) => a.step(store, grads),
            Optimizer::Sgd(s) => s.step(store, grads),
        }
        Ok(())
    }

    /// Checks the hyperparameters (public fields, so set by anyone): a finite learning rate
    /// and weight decay >= 0, Adam's β₁, β₂ in [0, 1) and ε > 0, SGD's momentum >= 0 (a NaN
    /// learning rate or β₁ = 1 turned every parameter into NaN).
    pub fn validate(&self) -> Result<(), NnError> {
        let bad = |field: &'static str, v: f64, expected: &'static str| {
            Err(NnError::Config {
                field,
                value: v.to_string(),
                expected,
            })
        };
        let (lr, wd) = match self {
            Optimizer::Adam(a) => (a.lr, a.weight_decay),
            Optimizer::Sgd(s) => (s.lr, s.weight_decay),
        };
        // (0 is allowed: a step schedule may decay the rate until it underflows)
        if !(lr >= 0.0 && lr.is_finite()) {
            return bad("optimizer.lr", lr, "a finite learning rate >= 0");
        }
        if !(wd >= 0.0 && wd.is_finite()) {
            return bad("optimizer.weight_decay", wd, "a finite weight decay >= 0");
        }
        match self {
            Optimizer::Adam(a) => {
                for (field, b) in [("optimizer.beta1", a.beta1), ("optimizer.beta2", a.beta2)] {
                    if !(0.0..1.0).contains(&b) {
                        return bad(field, b, "a value in [0, 1)");
                    }
                }
                if !(a.eps > 0.0 && a.eps.is_finite()) {
                    return bad("optimizer.eps", a.eps, "a positive finite epsilon");
                }
            }
            Optimizer::Sgd(s) => {
                if !(s.momentum >= 0.0 && s.momentum.is_finite()) {
                    return bad("optimizer.momentum", s.momentum, "a finite momentum >= 0");
                }
            }
        }
        Ok(())
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        match self {
            Optimizer::Adam(a) => a.lr,
            Optimizer::Sgd(s) => s.lr,
        }
    }

    /// Sets the learning rate (schedules call this at epoch boundaries).
    pub fn set_lr(&mut self, lr: f64) {
        match self {
            Optimizer::Adam(a) => a.lr = lr,
            Optimizer::Sgd(s) => s.lr = lr,
        }
    }
}

/// PyTorch's `StepLR`: `lr(epoch) = lr₀ · γ^⌊epoch / step_size⌋`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct StepLr {
    /// Epochs between decays.
    pub step_size: usize,
    /// Decay factor.
    pub gamma: f64,
}

impl StepLr {
    /// The schedule.
    ///
    /// # Errors
    /// If `step_size` is zero or `gamma` is not positive and finite.
    pub fn new(step_size: usize, gamma: f64) -> Result<Self, NnError> {
        if step_size == 0 {
            return Err(NnError::Config {
                field: "step_lr.step_size",
                value: "0".into(),
                expected: "at least 1",
            });
        }
        if !(gamma > 0.0 && gamma.is_finite()) {
            return Err(NnError::Config {
                field: "step_lr.gamma",
                value: gamma.to_string(),
                expected: "a positive finite factor",
            });
        }
        Ok(Self { step_size, gamma })
    }

    /// The learning rate of `epoch` (0-based) for base rate `base` (`base` itself for a
    /// `step_size` of 0, which [`StepLr::new`] and the training loop refuse).
    pub fn lr_at(&self, base: f64, epoch: usize) -> f64 {
        let decays = epoch.checked_div(self.step_size).unwrap_or(0);
        base * self.gamma.powi(i32::try_from(decays).unwrap_or(i32::MAX))
    }
}

/// Every gradient belongs to a parameter of `store` and has its shape.
fn check_gradients(store: &ParamStore<f32>, grads: &Gradients<f32>) -> Result<(), NnError> {
    for (id, g) in grads.iter() {
        if id.index() >= store.len() {
            return Err(NnError::Gradient {
                name: format!("#{}", id.index()),
                message: format!("no such parameter (the store has {})", store.len()),
            });
        }
        let p = store.value(id);
        if (g.nrows(), g.ncols()) != (p.nrows(), p.ncols()) {
            return Err(NnError::Gradient {
                name: store.name(id).to_string(),
                message: format!(
                    "{}×{} gradient for a {}×{} parameter",
                    g.nrows(),
                    g.ncols(),
                    p.nrows(),
                    p.ncols()
                ),
            });
        }
    }
    Ok(())
}

/// Rescales all gradients together so that their global Euclidean norm is at most `max_norm`
/// (PyTorch's `clip_grad_norm_`: factor `max_norm / (norm + 1e-6)` when `norm > max_norm`).
/// Returns the norm before clipping.
///
/// # Errors
/// [`NnError::Config`] unless `max_norm` is finite and > 0 (a negative one flipped every
/// gradient's sign, NaN clipped nothing).
pub fn clip_grad_norm(grads: &mut Gradients<f32>, max_norm: f64) -> Result<f64, NnError> {
    if !(max_norm > 0.0 && max_norm.is_finite()) {
        return Err(NnError::Config {
            field: "clip_norm",
            value: max_norm.to_string(),
            expected: "a positive finite norm",
        });
    }
    let norm = grads.global_norm();
    if norm > max_norm {
        grads.scale((max_norm / (norm + 1e-6)) as f32);
    }
    Ok(norm)
}

/// Copies every tensor of `src` into `dst` (same layout), e.g. to snapshot the best model.
pub(crate) fn copy_store(dst: &mut ParamStore<f32>, src: &ParamStore<f32>) {
    for id in src.ids() {
        let s: &Mat<f32> = src.value(id);
        let d = dst.value_mut(ParamId(id.0));
        for j in 0..s.ncols() {
            d.col_as_slice_mut(j).copy_from_slice(s.col_as_slice(j));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store with one 2 × 3 parameter and a gradient for it.
    fn problem() -> (ParamStore<f32>, Gradients<f32>) {
        let mut store = ParamStore::<f32>::new();
        let id = store
            .add_param("w", Mat::from_fn(2, 3, |i, j| (i + 2 * j) as f32 * 0.1))
            .unwrap();
        let mut g = Gradients::new();
        g.accumulate(
            id,
            &Mat::from_fn(2, 3, |i, j| 1.0 - (i * 3 + j) as f32 * 0.3),
        );
        (store, g)
    }

    #[test]
    fn adam_state_of_mismatched_lengths_restarts_the_moments() {
        // Moments as a damaged checkpoint could hold them: v missing, or m and v of different
        // lengths. The step starts both from zero (as for a parameter seen the first time).
        let reference = {
            let (mut store, g) = problem();
            let mut a = Adam::new(1e-2);
            a.t = 4;
            a.step(&mut store, &g);
            store.value(ParamId(0)).clone()
        };
        for (m, v) in [
            (vec![vec![0.5; 6]], vec![]),
            (vec![], vec![vec![0.5; 6]]),
            (vec![vec![0.5; 6]], vec![vec![0.5; 5]]),
            (vec![vec![0.5; 2]], vec![vec![0.5; 6]]),
        ] {
            let (mut store, g) = problem();
            let mut a = Adam::new(1e-2);
            a.t = 4;
            (a.m, a.v) = (m, v);
            a.step(&mut store, &g);
            assert_eq!(store.value(ParamId(0)), &reference);
            assert_eq!((a.m[0].len(), a.v[0].len()), (6, 6));
        }
    }

    #[test]
    fn adam_step_counts_from_a_damaged_checkpoint_saturate() {
        // A step count near u64::MAX overflowed (t = 0: infinite step), one of 2³¹ or more
        // went negative through `as i32` (bias correction −∞: parameters frozen). Both take
        // the bias-corrected limit β^t = 0, the step of a long-trained Adam.
        let reference = {
            let (mut store, g) = problem();
            let mut a = Adam::new(1e-2);
            a.t = 100_000;
            a.step(&mut store, &g);
            store.value(ParamId(0)).clone()
        };
        for t in [u64::MAX, u64::MAX - 1, 1 << 31, u64::from(u32::MAX)] {
            let (mut store, g) = problem();
            let mut a = Adam::new(1e-2);
            a.t = t;
            a.step(&mut store, &g);
            let got = store.value(ParamId(0));
            assert_eq!(got, &reference, "t = {t}");
        }
    }

    #[test]
    fn sgd_momentum_buffer_of_the_wrong_length_restarts() {
        let reference = {
            let (mut store, g) = problem();
            let mut s = Sgd::new(0.1);
            s.momentum = 0.9;
            s.step(&mut store, &g);
            store.value(ParamId(0)).clone()
        };
        let (mut store, g) = problem();
        let mut s = Sgd::new(0.1);
        s.momentum = 0.9;
        s.buf = vec![vec![3.0; 4]];
        s.step(&mut store, &g);
        assert_eq!(store.value(ParamId(0)), &reference);
    }
}
