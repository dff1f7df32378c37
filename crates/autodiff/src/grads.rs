//! The gradient store: parameter gradients keyed by parameter identity.

use faer::Mat;

use crate::kernels;
use crate::scalar::Scalar;

/// The identity of a parameter: a dense index assigned by whoever owns the parameters (the
/// parameter store of `smg-nn`). Gradients are stored under it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ParamId(pub u32);

impl ParamId {
    /// The index as `usize`.
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Gradients of parameters, accumulated by [`Tape::backward`](crate::Tape::backward) across
/// calls until [`Gradients::zero`]. Buffers are kept when zeroed, so a training loop allocates
/// them once.
#[derive(Debug, Clone, Default)]
pub struct Gradients<T: Scalar = f32> {
    slots: Vec<Option<Mat<T>>>,
    /// `live[i]` is false after `zero()`: the buffer's contents are stale and the next
    /// accumulation overwrites instead of adding.
    live: Vec<bool>,
}

impl<T: Scalar> Gradients<T> {
    /// An empty store.
    pub fn new() -> Self {
        Self {
            slots: Vec::new(),
            live: Vec::new(),
        }
    }

    /// Marks every gradient as zero (keeping the buffers).
    pub fn zero(&mut self) {
        self.live.iter_mut().for_each(|l| *l = false);
    }

    /// The accumulated gradient of `id`, or `None` if no backward pass has reached it since the
    /// last [`Gradients::zero`].
    pub fn get(&self, id: ParamId) -> Option<&Mat<T>> {
        let i = id.index();
        match (self.slots.get(i), self.live.get(i)) {
            (Some(Some(m)), Some(true)) => Some(m),
            _ => None,
        }
    }

    /// Mutable access to a live gradient (e.g. for clipping in place).
    pub fn get_mut(&mut self, id: ParamId) -> Option<&mut Mat<T>> {
        let i = id.index();
        match (self.slots.get_mut(i), self.live.get(i)) {
            (Some(Some(m)), Some(true)) => Some(m),
            _ => None,
        }
    }

    /// Iterates over the live gradients in increasing `ParamId` order.
    pub fn iter(&self) -> impl Iterator<Item = (ParamId, &Mat<T>)> {
        self.slots
            .iter()
            .zip(&self.live)
            .enumerate()
            .filter_map(|(i, (m, &l))| match (m, l) {
                (Some(m), true) => Some((ParamId(i as u32), m)),
                _ => None,
            })
    }

    /// Euclidean norm of all live gradients together, accumulated in `f64` in `ParamId` order.
    pub fn global_norm(&self) -> f64 {
        let mut s = 0.0f64;
        for (_, m) in self.iter() {
            for j in 0..m.ncols() {
                for &x in m.col_as_slice(j) {
                    let x = x.to_f64();
                    s += x * x;
                }
            }
        }
        s.sqrt()
    }

    /// Multiplies every live gradient by `s` (global-norm clipping).
    pub fn scale(&mut self, s: T) {
        for (m, &l) in self.slots.iter_mut().zip(&self.live) {
            if let (Some(m), true) = (m, l) {
                for j in 0..m.ncols() {
                    m.col_as_slice_mut(j).iter_mut().for_each(|x| *x *= s);
                }
            }
        }
    }

    /// Adds `g` into the gradient of `id` (used by backward and by callers that combine
    /// gradients computed on several tapes, in a fixed order).
    ///
    /// # Panics
    /// If a gradient of another shape is already stored under `id`.
    pub fn accumulate(&mut self, id: ParamId, g: &Mat<T>) {
        let i = id.index();
        if self.slots.len() <= i {
            self.slots.resize_with(i + 1, || None);
            self.live.resize(i + 1, false);
        }
        match &mut self.slots[i] {
            Some(m) if m.nrows() == g.nrows() && m.ncols() == g.ncols() => {
                if self.live[i] {
                    for j in 0..g.ncols() {
                        for (d, &x) in m.col_as_slice_mut(j).iter_mut().zip(g.col_as_slice(j)) {
                            *d += x;
                        }
                    }
                } else {
                    kernels::copy(m, g);
                }
            }
            Some(m) if self.live[i] => panic!(
                "smg-autodiff Gradients::accumulate: parameter {i} has a {}x{} gradient, got {}x{}",
                m.nrows(),
                m.ncols(),
                g.nrows(),
                g.ncols()
            ),
            slot => *slot = Some(g.clone()),
        }
        self.live[i] = true;
    }
}
